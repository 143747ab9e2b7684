"""The learned SinRef-6D network (pure PyTorch; the only package of sinref_app that imports torch).

Modules: :mod:`config` (named configurations ``paper``, ``cpu-small``, ``tiny``), :mod:`ssm`
(selective scan + Mamba block), :mod:`point_ssm` (KNN point tokens + Point SSM), :mod:`rgb_ssm`
(VMamba-style SS2D backbone), :mod:`geo` (GeoTransformer embedding and attention),
:mod:`network` (the two-stage matcher), :mod:`wsvd` (differentiable weighted SVD),
:mod:`loss`, :mod:`data` (BOP training pairs), :mod:`checkpoint` (safetensors), :mod:`train`,
:mod:`estimator` (the ``sinref`` / ``hybrid`` PoseEstimators), :mod:`benchmark`, :mod:`diagnose`
(correspondence accuracy against the all-background baseline on held-out pairs).

Fidelity to the published code (``shared/docs/model-notes.md``), and where this differs:

- Point SSM: every point is a token whose embedding pools its K nearest neighbours' offsets
  (K=16); the published group size 1 makes those embeddings constant. Tokens are scanned in
  Morton order of the focalised coordinates (published: input order); ``cpu-small`` alternates
  the scan direction per layer (``paper``: forward only, as published).
- RGB SSM: VMamba-style four-stage SS2D backbone trained from scratch (no ImageNet weights can be
  downloaded here); patch embedding / 2x2 patch merging are plain strided convolutions; fusion
  resamples the four stages to the stride-4 grid (published: 56x56) and features are bilinearly
  sampled at the points.
- Matching blocks: geometric self-attention + cross-attention on the sparse FPS tokens with the
  background token, then dense points attend to their cloud's sparse tokens with softmax
  attention (published: focused linear attention); the background token has no geometric
  embedding (published: a point at (100, 100, 100)).
- Iterations, loss, thresholds, pose noise for training stage 2, dual softmax and the gated
  soft correspondences follow the published code. Two optional loss changes exist for short runs:
  a WSVD soft-ADD term (``pose_loss_weight``) and a class weight of the background slot in the
  cross entropies (``bg_weight``, published 1; the shipped checkpoint uses 0.1 because with equal
  weights the argmax calls nearly every point background, see :mod:`loss` and
  :mod:`diagnose`); the estimator score is not the constant 1.
"""
