"""``sinref bench app``: the operator window's launch time, event-loop stall during "grasp all" and
STOP latency on the simulated cell.

The measurements run in child processes (``python -m sinref_app.bench.app``) so that the command
line never imports Qt and each launch is a cold start. Targets (issue 29): usable window < 3 s on
2 cores, longest stall during "grasp all" < 100 ms, STOP -> arm halted < 100 ms.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time


def register_bench(bsub: argparse._SubParsersAction) -> None:
    p = bsub.add_parser("app", help="operator window: launch -> usable, event-loop stall in grasp all, STOP latency")
    p.add_argument("--launches", type=int, default=3, help="cold launches to time (default 3)")
    p.add_argument("--url", default="sim://bench-app?objects=ycb:010,ycb:009",
                   help="simulated cell for the grasp-all and STOP runs")
    p.add_argument("--stops", type=int, default=5, help="STOP trials (default 5)")
    p.add_argument("--planner", default="pose", choices=("pose", "paper"))
    p.add_argument("--skip-run", action="store_true", help="only the launch timing")
    p.add_argument("--json", default=None, help="write the numbers to this JSON file")
    p.set_defaults(func=run)


def _child_env() -> dict:
    env = dict(os.environ)
    env.setdefault("QT_QPA_PLATFORM", "offscreen")
    return env


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sinref_app.cli.common import check_output_path
    from sinref_app.errors import SinrefError

    check_output_path(args.json, what="--json")
    out: dict = {"targets": {"launch_s": 3.0, "longest_stall_ms": 100.0, "stop_to_halt_ms": 100.0}}
    launches = []
    for _ in tqdm(range(args.launches), desc="launch", unit="run", file=sys.stderr):
        t0 = time.time()
        r = subprocess.run([sys.executable, "-m", "sinref_app.bench.app", "launch"], capture_output=True, text=True,
                           env=_child_env(), timeout=120)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
        if r.returncode != 0 or not lines:
            raise SinrefError(f"the window did not start: {r.stderr.strip().splitlines()[-1:] or r.returncode}")
        launches.append(json.loads(lines[-1])["usable_at"] - t0)
    out["launch_s"] = launches
    print(f"launch -> usable window: median {sorted(launches)[len(launches) // 2]:.2f} s, "
          f"max {max(launches):.2f} s over {len(launches)} cold starts (target < 3 s)")
    if not args.skip_run:
        print(f"grasp all + STOP on {args.url} (this takes a minute) ...", file=sys.stderr)
        r = subprocess.run([sys.executable, "-m", "sinref_app.bench.app", "run", "--url", args.url, "--stops",
                            str(args.stops), "--planner", args.planner], stdout=subprocess.PIPE, text=True,
                           env=_child_env(), timeout=1800)
        lines = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
        if r.returncode != 0 or not lines:
            raise SinrefError(f"the bench run failed (exit {r.returncode})")
        res = json.loads(lines[-1])
        out.update(res)
        print(f"connect to the sim cell: {res['connect_s']:.2f} s; taught {len(res['taught'])} objects")
        print(f"grasp all: {res['grasp_tally']} in {res['grasp_all_s']:.1f} s; longest event-loop stall "
              f"{res['longest_stall_ms']:.1f} ms (99th percentile {res['stall_p99_ms']:.1f} ms, "
              f"{res['heartbeats']} heartbeats of {res['heartbeat_period_ms']} ms; target < 100 ms)")
        print(f"  longest stall outside the simulated camera's renders: {res['longest_stall_outside_renders_ms']:.1f} ms;"
              f" longest render {res['longest_render_ms']:.1f} ms (pybullet's software renderer holds the GIL for"
              " a whole frame)")
        if res["stop_to_halt_ms"]:
            print(f"STOP -> arm halted: median {res['stop_to_halt_ms_median']:.1f} ms, max "
                  f"{res['stop_to_halt_ms_max']:.1f} ms over {len(res['stop_to_halt_ms'])} trials (target < 100 ms)")
    out["load_average_1min"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    if args.json:
        from sinref_app.io.atomic import atomic_write_json

        atomic_write_json(args.json, out)
    return 0
