"""`softbend bench band`: the prediction band of one design at six pressures, timed.

The paper's prototype (n = 8, Shore 70A) at 5, 10, ..., 30 kPa, the angle band by default
(--blocking adds the force band), solved from an empty cache (a temporary folder: a bench
of cache hits measures nothing) on --workers processes. Goal of the issue: under 60 s wall
on this 2-core machine; reported, never asserted. The load average before and after says
how shared the machine was; cpu_s (this process and its workers) / workers is the wall
time the solves would take on that many idle cores.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time

GOAL_WALL_S = 60.0
PRESSURES_KPA = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--method", choices=["surrogate", "montecarlo"], default="surrogate", help="(surrogate)"
    )
    parser.add_argument("--samples", type=int, default=256, help="Monte Carlo samples (256)")
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="processes (2)")
    parser.add_argument("--blocking", action="store_true", help="the force band too (pinned)")


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def run(args) -> dict:
    from simulator import Design
    from simulator.band import prediction_band

    load0 = os.getloadavg()
    cpu0 = _cpu_s()
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="softbend-bench-band-") as cache:
        res = prediction_band(
            Design(),
            PRESSURES_KPA,
            blocking="pinned" if args.blocking else None,
            method=args.method,
            samples=args.samples,
            workers=args.workers,
            cache_dir=cache,
            progress=lambda m: print(m, file=sys.stderr, flush=True),
        )
    wall = time.monotonic() - t0
    cpu = _cpu_s() - cpu0
    at25 = res.at(25.0)
    return {
        "benchmark": "band",
        "design": "paper prototype (n = 8, Shore 70A)",
        "pressures_kPa": PRESSURES_KPA,
        "method": res.method,
        "samples": res.samples,
        "fe_solves": res.solves,
        "blocking": bool(args.blocking),
        "workers": args.workers,
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 2),
        "wall_s_if_idle": round(cpu / max(1, args.workers), 2),
        "goal_wall_s": GOAL_WALL_S,
        "goal_met": wall < GOAL_WALL_S,
        "band_25kPa_deg": at25,
        "cpu_count": os.cpu_count(),
        "load_average_start": [round(v, 2) for v in load0],
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
    }
