"""``sinref sim-cell``: run the simulated cell alone, behind the real protocols.

Prints the device URLs it serves (``hses://``, ``dh-modbus-tcp://``, ``rgbd-stream://``) as one
line of JSON and runs until Ctrl-C or SIGTERM; any program can then open the cell with the real
drivers (``sinref device probe URL``, ``sinref grasp-all --camera … --robot … --gripper …``). The
control channel (staging, trial scenes, ground truth) is for harnesses and needs the printed key.
See :mod:`sinref_app.drivers.sim.server`.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim-cell", help="run the simulated cell as a process serving HSES, Modbus TCP and an RGB-D stream")
    p.add_argument("--url", default="sim://", help="the cell: sim://NAME?objects=ycb:010,lm:6&board=1&scale=0.5&seed=N")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sinref_app.drivers.sim.cell import CellConfig
    from sinref_app.drivers.sim.server import main

    CellConfig.from_url(args.url)  # a bad URL is a one-line error before anything starts
    return main(["--url", args.url])
