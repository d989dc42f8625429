"""`softbend design TARGET.toml`: the design (n, hardness, fields, cell layout) for targets.

A thin layer over simulator.targets (the target file) and simulator.inverse (the search,
the verifying solve). Prints the best designs with what each is predicted to do and how
far it is from the model's trusted range; writes the best as a Design TOML (--out) that
`simulate --design`, `ramp --design` and `specimen add --design` read.
Exit 0 when the best design meets every target (and hard limit) in the verifying solve;
1 when no design does (the closest is still printed and written, with what it misses);
2 on a bad target file (one line, nothing solved).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design",
        help="find the design that meets target angles and forces (inverse design)",
        description="Search the designs a target file allows (Shore grades, n range, "
        "continuous Design fields, the cell layout) with the FE model for the one that meets "
        "its [[target]] angles and forces, re-solve the best from scratch to verify it, and "
        "write it as a Design TOML. See simulator/targets.py for the file's keys.",
    )
    p.add_argument("target", metavar="TARGET.toml", help="the target file")
    p.add_argument("--out", metavar="DESIGN.toml", help="write the best design here")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    g.add_argument("--dask", metavar="ADDRESS", help="a dask.distributed scheduler address")
    p.add_argument(
        "--no-band",
        action="store_true",
        help="skip the best design's prediction band over the manufacturing tolerances "
        "(about 9 more FE solves per quantity; a target the band crosses is at risk)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.errors import BadInput, RunFailed
    from simulator.fit import design_toml
    from simulator.inverse import design_search
    from simulator.targets import TargetError, read_target_file

    try:
        spec = read_target_file(args.target)
    except TargetError as exc:
        raise BadInput(str(exc)) from None
    if args.workers is not None and args.workers < 1:
        raise BadInput("--workers must be at least 1")
    if args.out and not Path(args.out).resolve().parent.is_dir():
        raise BadInput(f"--out {args.out}: its folder does not exist")
    out = design_search(
        spec,
        workers=args.workers or 1,
        dask=args.dask,
        progress=lambda msg: print(f"softbend design: {msg}", file=sys.stderr, flush=True),
    )
    doc = out.to_dict()
    if not args.no_band and not args.dask:
        from simulator.design_band import target_bands

        out.band = target_bands(
            out.best["design"],
            spec.targets,
            workers=args.workers or 1,
            progress=lambda msg: print(f"softbend design: {msg}", file=sys.stderr),
        )
        doc["band"] = out.band
    if args.out:
        verdict = (
            "meets every target" if out.meets else "CLOSEST, misses: " + "; ".join(out.missed())
        )
        header = f"softbend design {args.target}: {out.best['choice']}, {verdict}\n" + "\n".join(
            f"{p['target']}: predicted {_fmt(p['value'])}" for p in out.best["predicted"]
        )
        Path(args.out).write_text(design_toml(out.best["design"], header))
        doc["out"] = str(args.out)
    if args.json:
        print(json.dumps(doc))
    else:
        print_human(out)
    if out.verified is not None and not out.verified["meets"] and out.meets:
        raise RunFailed(
            "the best design met the targets in the search but not in the verifying solve"
        )
    if not out.meets:
        print(
            f"softbend design: no design meets the targets; the closest ({out.best['choice']}) "
            f"misses: {'; '.join(out.missed())}",
            file=sys.stderr,
        )
        return 1
    return 0


def _fmt(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def print_human(out) -> None:
    vary = list(out.spec.vary)
    for rank, c in enumerate(out.candidates, 1):
        d = c["design"]
        fields = ", ".join(f"{k} {d[k]:.4g}" for k in vary)
        head = f"{rank}. {c['choice']}" + (f", {fields}" if fields else "")
        print(f"{head}: {'meets' if c['meets'] else 'misses'}")
        for p in c["predicted"]:
            ok = "meets" if p["meets"] else "MISSES"
            by = "" if p["margin"] is None else f" by {abs(p['margin']):.3g}"
            print(f"     {p['target']}: {_fmt(p['value'])} ({ok}{by})")
        for key, t in c["trust"].items():
            flags = (["EXCEEDS the hard limit"] if t["exceeds_limit"] else []) + t["flags"]
            flag = "; ".join(flags) or "within the trusted range"
            limit = f", hard limit {t['hard_limit']:g}" if t["hard_limit"] is not None else ""
            print(f"     largest {key.replace('_', ' ')} {_fmt(t['value'])}{limit}: {flag}")
    v = out.verified
    if v is not None and "error" in v:
        print(f"the verifying solve failed: {v['error']}")
    elif v is not None:
        print(
            f"verified from scratch ({v['load_path_kPa_step']:g} kPa steps): "
            f"{'meets' if v['meets'] else 'MISSES'}; largest difference from the search "
            f"{_fmt(v['max_abs_difference'])}"
        )
    band = out.band
    if band and "error" in band:
        print(f"the best design's band: {band['error']}")
    elif band:
        for r in band["targets"]:
            if r.get("band", True) is None:
                print(f"band, {r['target']}: {r['why']}")
                continue
            risk = "AT RISK: the band crosses the target" if r["at_risk"] else "inside"
            print(
                f"band (5-95 % over the tolerances), {r['target']}: "
                f"{_fmt(r['p05'])} to {_fmt(r['p95'])}: {risk}"
            )
    print(f"{out.evaluations} FE solves, {out.took_s:.1f} s", file=sys.stderr)
