"""`softbend bench design`: how long an inverse design takes (simulator.inverse).

Default case (the issue's): 3 Shore grades (60A, 70A, 80A) x n 6-12 x one continuous field
(b_mm in 1.3-1.8 mm), one tip-angle target (30 +/- 1 deg at 20 kPa): 21 choices. With
--layout: a two-target layout search, 70A, n 8, b_mm in 1.3-1.8, `layout = "search"` (14
ring patterns, simulator/layouts.py), targets: tip angle 12 +/- 1.5 deg at 20 kPa and the
fixed half straight (angle at station 0.5 at most 3 deg). Prints the wall time, the CPU
time (workers and this process; divided by the workers, the wall time on that many idle
cores), the FE solves, the best design and whether it met and verified, and the load
average before and after. Goals (reported, never asserted): 60 s for the default case,
300 s for the layout search, on 2 workers.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time

GOAL_S = {"grades-n-b": 60.0, "layout-search": 300.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (2)")
    parser.add_argument(
        "--layout", action="store_true", help="the two-target layout search instead"
    )


def case(layout: bool) -> dict:
    """The benchmark's target file, as its TOML content."""
    if layout:
        return {
            "hardness": ["70A"],
            "n": 8,
            "layout": "search",
            "vary": {"b_mm": [1.3, 1.8]},
            "target": [
                {"quantity": "angle_deg", "at_kPa": 20, "value": 12.0, "tolerance": 1.5},
                {"quantity": "angle_deg", "at_kPa": 20, "station": 0.5, "max": 3.0},
            ],
        }
    return {
        "hardness": ["60A", "70A", "80A"],
        "n": [6, 12],
        "vary": {"b_mm": [1.3, 1.8]},
        "target": [{"quantity": "angle_deg", "at_kPa": 20, "value": 30.0, "tolerance": 1.0}],
    }


def run(args) -> dict:
    from simulator.inverse import design_search
    from simulator.targets import parse_targets

    name = "layout-search" if getattr(args, "layout", False) else "grades-n-b"
    workers = max(1, int(getattr(args, "workers", 2) or 1))
    spec = parse_targets(case(name == "layout-search"))
    load0 = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    c0, t0 = time.process_time(), time.perf_counter()
    out = design_search(
        spec, workers=workers, progress=lambda m: print(f"bench design: {m}", file=sys.stderr)
    )
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime) + time.process_time() - c0
    best = out.best
    return {
        "benchmark": "design",
        "case": name,
        "target_file": case(name == "layout-search"),
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "wall_s": round(wall, 2),
        "cpu_s": round(cpu, 1),
        "wall_s_if_idle": round(cpu / workers, 1),
        "evaluations": out.evaluations,
        "cpu_s_per_evaluation": round(cpu / max(out.evaluations, 1), 2),
        "best_choice": best["choice"],
        "best_fields": {k: best["design"][k] for k in spec.vary},
        "best_predicted": [p["value"] for p in best["predicted"]],
        "meets": out.meets,
        "verified": out.verified["meets"] if out.verified else None,
        "verified_max_abs_difference": out.verified["max_abs_difference"] if out.verified else None,
        "goal_s": GOAL_S[name],
        "goal_reached": wall <= GOAL_S[name],
        "goal_reached_if_idle": cpu / workers <= GOAL_S[name],
        "load_average_before": [round(v, 2) for v in load0],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
    }
