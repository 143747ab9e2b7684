#!/usr/bin/env python
"""ADD(-S)-0.1d recall of the geometric estimator with and without the plausibility gates, first N
targets per object of a BOP set (GT used for scoring only). Usage: .venv/bin/python docs/scripts/measure_gates.py data/bench 10  (docs/reliability.md)"""
import sys, collections, numpy as np
from sinref_app.io.bop import BopDataset
from sinref_app.io.bop_protocol import load_refs
from sinref_app.metrics.pose_errors import add_or_adds
from sinref_app.bench.predict import build_references
from sinref_app.app.estimators import _build
from sinref_app.estimation.plausibility import gate_estimate
ds = BopDataset(sys.argv[1]); refs = load_refs(ds); references = build_references(ds, refs, "test")
est = _build("geometric", None); infos = ds.models_info
per = collections.Counter(); n = hit_raw = hit_gated = rej = rej_right = 0; reasons = collections.Counter()
for sid in ds.scene_ids():
    sc = ds.scene(sid)
    for im_id, gi, gt in sc.instances():
        if gt.obj_id not in references or (sid, im_id) == tuple(refs[gt.obj_id]) or per[gt.obj_id] >= int(sys.argv[2]):
            continue
        per[gt.obj_id] += 1; n += 1
        d = sc.load_depth_m(im_id); m = sc.load_mask_visib(im_id, gi)
        e = est.estimate(references[gt.obj_id], sc.load_rgb(im_id), d, sc.camera(im_id).intrinsics, m)
        g = gate_estimate(e, references[gt.obj_id], d, m)
        right = e.ok and add_or_adds(e.T_obj2cam, gt.T_obj2cam, ds.load_model(gt.obj_id).vertices, infos[gt.obj_id].is_symmetric) < 0.1 * infos[gt.obj_id].diameter
        hit_raw += right; hit_gated += right and g.ok
        if e.ok and not g.ok:
            rej += 1; rej_right += right; reasons[g.reason.split(":")[1].split("(")[0].strip()[:40]] += 1
print(f"{n} queries: recall ungated {100*hit_raw/n:.1f} %, gated {100*hit_gated/n:.1f} %; rejected {rej} poses, {rej_right} of them right")
for k, v in reasons.items(): print(f"  {v:3d}  {k}")
