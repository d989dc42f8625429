"""`softbend simulate --band`: the prediction band from the manufacturing tolerances.

A thin layer over simulator.band.prediction_band: per pressure the nominal value and the
5/50/95 % quantiles of the angle (JSON `band`) and, with --blocking, of the blocking force
(`force_band`). Default method: the quadratic surrogate (9 FE solves); --samples N (or
--method montecarlo) draws N designs instead. Cached on disk ($SOFTBEND_CACHE/band).
"""

from __future__ import annotations

import json
import sys


def add_band_arguments(p) -> None:
    g = p.add_argument_group("prediction band (--band)")
    g.add_argument(
        "--band",
        action="store_true",
        help="the band of the angle (and with --blocking of the force) over the "
        "manufacturing tolerances: nominal and 5/50/95 %% quantiles per pressure",
    )
    g.add_argument(
        "--samples",
        type=int,
        default=None,
        metavar="N",
        help="Monte Carlo with N drawn designs (default: the 9-solve surrogate)",
    )
    g.add_argument(
        "--method",
        choices=["surrogate", "montecarlo"],
        default=None,
        help="surrogate (quadratic response surface, 9 solves; default) or montecarlo "
        "(--samples designs, default 256)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    g.add_argument(
        "--workers", type=int, default=2, metavar="N", help="worker processes (default 2)"
    )
    g.add_argument("--no-cache", action="store_true", help="solve every design again")


def run_band(args, design, pressures, nsub) -> int:
    from rig.errors import BadInput
    from simulator.band import DEFAULT_SAMPLES, BandError, prediction_band

    if args.vtu or args.png:
        raise BadInput("--vtu and --png draw one path; they do not go with --band")
    if nsub != 1 or args.tube_nodes not in (None, "junctions") or args.no_trace_limit:
        raise BadInput("--band solves the default model (no --nsub, --tube-nodes, ...)")
    method = args.method or ("montecarlo" if args.samples is not None else "surrogate")
    if method == "surrogate" and args.samples is not None:
        raise BadInput("--samples is the Monte Carlo's; it does not go with --method surrogate")
    samples = args.samples if args.samples is not None else DEFAULT_SAMPLES
    if method == "montecarlo" and not 2 <= samples <= 100000:
        raise BadInput(f"--samples must be between 2 and 100000, got {samples}")
    if not 1 <= args.workers <= 64:
        raise BadInput(f"--workers must be between 1 and 64, got {args.workers}")

    def progress(msg: str) -> None:
        print(f"softbend simulate: {msg}", file=sys.stderr, flush=True)

    try:
        res = prediction_band(
            design,
            [p for p in pressures if p > 0],
            blocking=args.blocking,
            method=method,
            samples=samples,
            seed=args.seed,
            workers=args.workers,
            use_cache=not args.no_cache,
            progress=progress,
        )
    except BandError as exc:
        print(f"softbend simulate: {exc}", file=sys.stderr)
        return 1
    doc = res.to_dict()
    if args.json:
        print(json.dumps(doc))
        return 0
    what = f"{res.method}, {res.solves} FE designs ({res.solved} solved now)"
    print(f"prediction band over the manufacturing tolerances ({what}):")
    for name, rows, unit in (("angle", res.angle, "deg"), ("force", res.force, "N")):
        if rows is None:
            continue
        print(f"{name} ({unit}){'':4}{'nominal':>9} {'p05':>9} {'p50':>9} {'p95':>9}")
        for r in rows:
            print(
                f"{r['pressure_kPa']:8.3f} kPa {r['nominal']:9.3f} {r['p05']:9.3f} "
                f"{r['p50']:9.3f} {r['p95']:9.3f}"
            )
    for note in res.notes:
        print(f"note: {note}", file=sys.stderr)
    print(f"wall {res.wall_s:.1f} s", file=sys.stderr)
    return 0
