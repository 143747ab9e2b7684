"""Where looking again pays: pick rate against the viewpoint gap, from ``sinref grasp-all --sim --json`` runs.

Each run's JSON holds, per trial object, every find's viewpoint gap (degrees between the query's
and the reference's viewing directions in the object frame, from the estimated pose, no ground
truth) and whether it ended in the bin. The gap of an object is that of its first estimate (what a
single look would have had to go on). :func:`gap_table` bins objects by it; :func:`plot_gap` draws
one pick-rate curve per run (e.g. ``--look-again off`` against ``on``), with the objects per bin.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

#: gap bins (degrees); objects never posed form their own "no pose" bin
GAP_BINS_DEG = (0.0, 30.0, 60.0, 90.0, 120.0, 180.0)


def first_gap(obj: dict) -> float | None:
    """The viewpoint gap (deg) of the object's first estimate in a trial, None if never posed."""
    for f in obj.get("finds", []):
        if f.get("gap_deg") is not None:
            return float(f["gap_deg"])
    return None


def gap_table(run: dict) -> list[dict]:
    """Per gap bin (and "no pose"): objects, picked, pick rate."""
    rows = []
    objs = [o for t in run.get("trials", []) for o in t["objects"]]
    gaps = [first_gap(o) for o in objs]
    for lo, hi in zip(GAP_BINS_DEG[:-1], GAP_BINS_DEG[1:]):
        sel = [o for o, g in zip(objs, gaps) if g is not None and lo <= g < hi + (1e-9 if hi == GAP_BINS_DEG[-1] else 0)]
        rows.append(_row(f"{lo:.0f}-{hi:.0f}", (lo + hi) / 2, sel))
    rows.append(_row("no pose", None, [o for o, g in zip(objs, gaps) if g is None]))
    return rows


def _row(label: str, centre: float | None, objs: list[dict]) -> dict:
    picked = sum(bool(o["in_bin"]) for o in objs)
    return {"bin": label, "centre_deg": centre, "objects": len(objs), "picked": picked,
            "pick_rate": picked / len(objs) if objs else None}


def plot_gap(runs: dict[str, dict], out: Path) -> None:
    """One pick-rate curve per run (label -> run JSON) over the gap bins, counts beside the points."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=120)
    for i, (label, run) in enumerate(runs.items()):
        rows = [r for r in gap_table(run) if r["centre_deg"] is not None and r["objects"]]
        x = [r["centre_deg"] for r in rows]
        y = [100.0 * r["pick_rate"] for r in rows]
        line, = ax.plot(x, y, marker="o", label=label)
        for r, xi, yi in zip(rows, x, y):
            ax.annotate(f"{r['picked']}/{r['objects']}", (xi, yi), textcoords="offset points", xytext=(4, 6 - 14 * i),
                        fontsize=8, color=line.get_color())
    ax.set_xlabel("viewpoint gap of the first estimate (deg, object frame)")
    ax.set_ylabel("objects picked (%)")
    ax.set_xlim(0, 180)
    ax.set_ylim(0, 105)
    ax.set_xticks(np.asarray(GAP_BINS_DEG))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left")
    ax.set_title("grasp all: pick rate against the viewpoint gap")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


def load_run(path: Path) -> dict:
    """A grasp-all JSON (typed error if missing or not one)."""
    from sinref_app.errors import CorruptFileError, InputError

    if not Path(path).is_file():
        raise InputError(f"grasp-all report not found: {path}")
    try:
        run = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise CorruptFileError(f"{path} is not a readable JSON report: {e}") from e
    if not isinstance(run, dict) or not isinstance(run.get("trials"), list):
        raise CorruptFileError(f"{path} is not a `sinref grasp-all --sim --json` report (no trials)")
    return run


__all__ = ["GAP_BINS_DEG", "first_gap", "gap_table", "load_run", "plot_gap"]
