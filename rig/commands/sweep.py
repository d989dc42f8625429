"""`softbend sweep`: the paper's Figure 6 parameter sweep (n x E x pressures).

Writes DIR/sweep.csv (appended as designs finish; rerun the same command to resume after
Ctrl-C or a crash), DIR/heatmap_<P>kPa.png per pressure and DIR/optimum.json.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

from rig.units import list_arg, range_arg

_INT_RANGE = re.compile(r"^\s*(\d+)\s*(?::\s*(\d+)\s*(?::\s*(\d+)\s*)?)?$")


def count_range(text: str) -> list[int]:
    """`6:12`, `6:12:2`, `8` or `6,8,10`: whole numbers of cells (rig.units has no
    dimensionless quantity, so this mirrors its range syntax for counts)."""
    parts = [t for t in str(text).split(",")] if "," in str(text) else [str(text)]
    out: list[int] = []
    for part in parts:
        m = _INT_RANGE.match(part)
        if not m:
            raise argparse.ArgumentTypeError(
                f"cannot read {part!r} as whole numbers (give 6:12, 6:12:2, 8 or 6,8,10)"
            )
        start = int(m[1])
        stop = int(m[2]) if m[2] is not None else start
        step = int(m[3]) if m[3] is not None else 1
        if step < 1 or stop < start:
            raise argparse.ArgumentTypeError(f"range {part!r} is empty or its step is not >= 1")
        out.extend(range(start, stop + 1, step))
    if len(out) > 1000:
        raise argparse.ArgumentTypeError(f"{text!r} gives {len(out)} values; that is too many")
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="parameter sweep over n and E (the paper's Figure 6)",
        description="Solve every design of an n x E grid over a pressure path; write "
        "sweep.csv (resumable), one heatmap per pressure and optimum.json.",
    )
    p.add_argument(
        "--n",
        type=count_range,
        default=None,
        metavar="RANGE",
        help="cells along the tube: 6:12 (default), 8 or 6,8,10",
    )
    p.add_argument(
        "--E",
        dest="E_MPa",
        type=range_arg("modulus", "MPa"),
        default=None,
        metavar="RANGE",
        help="cell Young's modulus in MPa: 4:20:1 (default), or 7.02,11.76",
    )
    p.add_argument(
        "--pressures",
        dest="pressures_kPa",
        type=list_arg("pressure", "kPa"),
        default=None,
        metavar="LIST",
        help="pressures in kPa: 5,15,30 (default); at most 30 kPa",
    )
    p.add_argument(
        "--design",
        default=None,
        metavar="FILE",
        help="base design (TOML) for every other parameter; default: the paper's prototype",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if present)")
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local worker processes (default: the CPU count; 1 runs in this process)",
    )
    p.add_argument(
        "--dask",
        default=None,
        metavar="ADDRESS",
        help="submit to an existing dask.distributed scheduler (e.g. tcp://host:8786)",
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds; unfinished designs are left for a rerun to resume",
    )
    p.add_argument("--fresh", action="store_true", help="discard DIR/sweep.csv, do not resume")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.add_argument("--json", action="store_true", help="print one JSON summary on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.errors import BadInput, RunFailed
    from simulator.sweep import (
        FIG6_E_MPA,
        FIG6_N,
        FIG6_PRESSURES_KPA,
        SweepError,
        grid_params,
        run_sweep,
    )

    n_values = args.n if args.n is not None else FIG6_N
    E_values = args.E_MPa if args.E_MPa is not None else FIG6_E_MPA
    pressures = args.pressures_kPa if args.pressures_kPa is not None else FIG6_PRESSURES_KPA
    bad_n = [n for n in n_values if n < 1 or n != int(n)]
    if bad_n:
        raise BadInput(f"--n takes whole numbers >= 1, got {bad_n[0]:g}")
    if any(e <= 0 for e in E_values):
        raise BadInput("--E must be positive")
    if any(p <= 0 or p > 30.0 for p in pressures):
        raise BadInput("--pressures must lie in (0, 30] kPa (the actuator's safety limit)")
    if args.workers is not None and args.workers < 1:
        raise BadInput(f"--workers must be at least 1, got {args.workers}")
    base = _base_design(args.design) if args.design else None
    try:
        params = grid_params(n_values, E_values, base=base)
        summary = run_sweep(
            params,
            pressures,
            args.out,
            workers=args.workers,
            dask=args.dask,
            progress=not args.no_progress,
            fresh=args.fresh,
            time_budget_s=args.time_budget,
        )
    except SweepError as exc:
        raise RunFailed(str(exc)) from None
    except KeyboardInterrupt:
        print(
            f"softbend sweep: interrupted; {args.out}/sweep.csv keeps the finished designs, "
            "rerun the same command to resume",
            file=sys.stderr,
        )
        raise
    except OSError as exc:
        # dask: an unreachable scheduler is an OSError (TimeoutError) from Client()
        if args.dask:
            raise RunFailed(f"cannot use dask scheduler {args.dask}: {exc}") from None
        raise
    doc = summary.to_dict()
    doc["base_design"] = base
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{doc['designs_total']} designs ({doc['designs_run']} run, "
            f"{doc['designs_skipped']} from the CSV) in {doc['wall_s']:.1f} s -> {doc['csv']}",
            file=sys.stderr,
        )
        for e in doc["optimum"]["pressures"]:
            m, paper = e["model"], e["paper"]
            line = f"{e['pressure_kPa']:g} kPa: "
            if m:
                flag = " (next to a failed design)" if m["next_to_failed"] else ""
                line += (
                    f"optimum n={m['n']} E={m['E_MPa']:g} MPa (E/mu {m['E_over_mu']:g}) "
                    f"{m['angle_deg']:.1f} deg{flag}"
                )
            else:
                line += "no design reached this pressure"
            line += f"; {e['designs_reached']}/{e['designs']} reached"
            if paper:
                line += f"; paper n={paper['n']} E/mu {paper['E_over_mu']:g}"
            print(line)
    return 0


def _base_design(path: str) -> dict:
    """Design keyword arguments from a TOML file, without n and E (the swept ones)."""
    import dataclasses

    from rig.errors import BadInput

    try:
        from simulator import Design
    except ImportError as exc:
        raise BadInput(f"--design needs the simulator's Design: {exc}") from None
    try:
        d = Design.from_toml(path)
    except FileNotFoundError:
        raise BadInput(f"design file {path} does not exist") from None
    except (ValueError, OSError) as exc:
        raise BadInput(f"design file {path}: {exc}") from None
    out = {}
    for f in dataclasses.fields(d):
        if f.name in ("n", "E_MPa"):
            continue
        v = getattr(d, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out
