"""python -m simulator.continuum [--quick] [--json] [--out FILE]: rerun the model-form study.

Without --quick the results go to simulator/reproduction/continuum.json (read by
simulator/reproduce_doc.py for REPRODUCTION.md), unless --out names another file.
Progress (one line per mesh) on stderr; --json prints the one JSON document on stdout.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from simulator.continuum.study import (
    run_study,
    stderr_progress,
    update_actuator,
    update_corrections,
    update_ring,
    update_ring_interface,
    update_ring_trend,
)

RESULTS = pathlib.Path(__file__).resolve().parent.parent / "reproduction" / "continuum.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m simulator.continuum", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="the coarsest two cell meshes only")
    ap.add_argument("--json", action="store_true", help="print the JSON document on stdout")
    ap.add_argument(
        "--out",
        type=pathlib.Path,
        help="write the JSON here (default: full run "
        "to simulator/reproduction/continuum.json, quick run nowhere)",
    )
    ap.add_argument(
        "--only-ring",
        action="store_true",
        help="recompute only the ring cases of the recorded results file (or --out)",
    )
    ap.add_argument(
        "--only-ring-trend",
        action="store_true",
        help="recompute only the ring at n = 6 and 10 (two coarse meshes)",
    )
    ap.add_argument(
        "--only-ring-interface",
        action="store_true",
        help="recompute only the ring with the tube's mid-surface at R (two coarse meshes)",
    )
    ap.add_argument(
        "--only-actuator",
        action="store_true",
        help="recompute only the whole actuator in 3-D (linear, coarse meshes)",
    )
    ap.add_argument(
        "--only-corrections",
        action="store_true",
        help="recompute only the corrections, from the recorded continuum values",
    )
    args = ap.parse_args(argv)
    if args.out is not None and not args.out.parent.is_dir():
        print(f"error: no folder {args.out.parent} for --out", file=sys.stderr)
        return 2
    only = (
        args.only_ring,
        args.only_corrections,
        args.only_ring_trend,
        args.only_ring_interface,
        args.only_actuator,
    )
    if any(only):
        out = args.out if args.out is not None else RESULTS
        if not out.is_file():
            print(f"error: --only-* needs a recorded study in {out}", file=sys.stderr)
            return 2
        doc = json.loads(out.read_text())
        if args.only_ring:
            doc = update_ring(doc, progress=stderr_progress)
        if args.only_ring_trend:
            doc = update_ring_trend(doc, progress=stderr_progress)
        if args.only_ring_interface:
            doc = update_ring_interface(doc, progress=stderr_progress)
        if args.only_actuator:
            doc = update_actuator(doc, progress=stderr_progress)
        if args.only_corrections:
            doc = update_corrections(doc, progress=stderr_progress)
    else:
        doc = run_study(quick=args.quick, progress=stderr_progress)
        out = args.out if args.out is not None else (None if args.quick else RESULTS)
    text = json.dumps(doc, indent=1, sort_keys=True)
    if out is not None:
        out.write_text(text + "\n")
        print(f"wrote {out}", file=sys.stderr)
    if args.json:
        print(text)
    else:
        for c in doc["cases"]:
            print(
                f"{c['name']:9s} {c['quantity']:8s} reduced {c['reduced']:8.4f} continuum "
                f"{c['continuum']:8.4f} ({c['error_pct']:+6.1f} %; mesh change "
                f"{c['mesh_change_pct']:+.2f} %)",
                file=sys.stderr,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
