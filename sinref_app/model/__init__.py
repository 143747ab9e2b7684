"""The learned SinRef-6D network (pure PyTorch; the only package of sinref_app that imports torch).

Modules: :mod:`config` (named configurations), :mod:`ssm` (selective scan + Mamba block),
:mod:`point_ssm` (KNN point tokens + Point SSM), :mod:`rgb_ssm` (VMamba-style SS2D backbone),
:mod:`geo` (GeoTransformer embeddings and attention), :mod:`network` (the two-stage matcher),
:mod:`wsvd` (differentiable weighted SVD), :mod:`loss`, :mod:`checkpoint`, :mod:`data`,
:mod:`train`, :mod:`estimator` (the :class:`~sinref_app.estimation.interface.PoseEstimator`),
:mod:`benchmark`.
"""
