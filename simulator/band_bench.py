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
import math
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


# --------------------------------------------------------------------------- the reference

REFERENCE_PATH = "simulator/band_reference.json"


def build_reference(samples: int = 256, seed: int = 0, pressures=PRESSURES_KPA, cache_dir=None):
    """The recorded comparison: the surrogate's 9 FE responses and a `samples`-sample Monte
    Carlo's, both from the band cache (only what is cached: solve them first with
    `softbend simulate --band --samples 256 --pressures 5,10,15,20,25,30`). Returns the
    document of simulator/band_reference.json (tests/test_band.py reads it)."""
    import numpy as np

    from simulator import Design
    from simulator.band import (
        DIGITS,
        _design_dict,
        _values,
        band_rows,
        compare_bands,
        draw_deviations,
        eval_quadratic,
        quadratic_from_points,
        solve_designs,
        surrogate_points,
    )
    from simulator.provenance import core_fingerprint
    from simulator.tolerances import TOLERANCES, apply_deviations

    names = list(TOLERANCES)
    ps = [float(p) for p in pressures]

    def responses(z):
        ds = [_design_dict(apply_deviations(Design(), dict(zip(names, r)), DIGITS)) for r in z]
        got, _ = solve_designs(ds, ps, [], "pinned", cache_dir=cache_dir, cached_only=True)
        return [None if r is None else _values(r, "angle_deg", ps).tolist() for r in got]

    zs = surrogate_points()
    sur = responses(zs)
    if any(r is None for r in sur):
        raise RuntimeError("the surrogate's points are not all in the band cache")
    zm = draw_deviations(samples, seed)
    mc = responses(zm)
    keep = [i for i, r in enumerate(mc) if r is not None and all(map(math.isfinite, r))]
    mc_vals = np.array([mc[i] for i in keep])
    f0, g, h = quadratic_from_points(np.array(sur))
    nominal = np.array(sur[0])
    mc_rows = band_rows(ps, nominal, mc_vals)
    sur_rows = band_rows(ps, nominal, eval_quadratic(f0, g, h, draw_deviations(20000, seed)))
    at_mc = eval_quadratic(f0, g, h, zm[keep])  # the surrogate at the Monte Carlo's draws
    lo = np.array([r["p05"] for r in sur_rows])
    hi = np.array([r["p95"] for r in sur_rows])
    inside = ((mc_vals >= lo) & (mc_vals <= hi)).mean(axis=0)
    return {
        "what": "angle band of the paper's prototype: surrogate (9 FE solves) vs Monte Carlo",
        "core_fingerprint": core_fingerprint(),
        "pressures_kPa": ps,
        "seed": seed,
        "samples_planned": samples,
        "samples": len(keep),
        "surrogate_z": zs.tolist(),
        "surrogate_angle_deg": sur,
        "mc_z": zm[keep].round(6).tolist(),
        "mc_angle_deg": mc_vals.round(5).tolist(),
        "mc_band": mc_rows,
        "surrogate_band": sur_rows,
        "difference": compare_bands(mc_rows, sur_rows),
        "coverage_of_mc_by_surrogate_band": [round(float(x), 4) for x in inside],
        "surrogate_rms_error_at_mc_draws_deg": [
            round(float(x), 5) for x in np.sqrt(np.mean((at_mc - mc_vals) ** 2, axis=0))
        ],
    }


if __name__ == "__main__":  # python -m simulator.band_bench: (re)write the reference file
    import json
    import math  # noqa: F401  (build_reference's)

    doc = build_reference()
    with open(REFERENCE_PATH, "w", encoding="utf-8") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print(json.dumps({k: doc[k] for k in ("samples", "difference")}, indent=1))
