"""`softbend report RUN_DIR...`: the sim-versus-experiment report (HTML + figures + summary)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="the sim-versus-experiment report of one or more run folders",
        description="Write one self-contained HTML report (figures embedded, printable) of "
        "the run folders, with the PNG and SVG of every figure and a summary CSV/JSON beside "
        "it. The simulator's prediction for each run's design is computed and cached on disk "
        "($SOFTBEND_CACHE, default ~/.cache/softbend) with --sim auto.",
    )
    p.add_argument("run_dirs", nargs="*", metavar="RUN_DIR", help="run folder(s)")
    p.add_argument(
        "--campaign", metavar="NAME", help="the runs of a campaign (DATA/campaigns/NAME/)"
    )
    p.add_argument("--specimen", metavar="ID", help="the runs of a registered specimen")
    p.add_argument("--data", metavar="DIR", help="data folder (default ./runs, or $SOFTBEND_DATA)")
    p.add_argument(
        "--study",
        action="store_true",
        help="the study section (runs grouped by design and specimen) even for one run "
        "(default: with more than one run, --campaign or --specimen)",
    )
    p.add_argument(
        "--band",
        default=None,
        metavar="auto|none|FILE",
        help="the study's prediction band: auto (simulator.band over the manufacturing "
        "tolerances, cached), none, or a `softbend simulate --band --json` file (or a list "
        "of them, one per design) (default: auto with --sim auto, else none)",
    )
    p.add_argument(
        "--out",
        metavar="FILE",
        help="the HTML file to write (default: RUN_DIR/report.html for one run, "
        "report.html in the runs' common folder for several)",
    )
    p.add_argument(
        "--sim",
        default="auto",
        metavar="auto|none|FILE",
        help="auto: run the simulator for each run's design (cached); none: no prediction; "
        "FILE: a `softbend simulate --json` document, or a Design TOML (`softbend fit "
        "--out`, `simulate --design`) predicted for every run (default: auto)",
    )
    p.add_argument("--cache-dir", metavar="DIR", help="simulator cache folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.errors import BadInput
    from rig.report.study_page import study_run_dirs

    if not args.run_dirs and args.campaign is None and args.specimen is None:
        raise BadInput("give run folders, --campaign NAME or --specimen ID")
    if args.band not in (None, "auto", "none") and not Path(args.band).is_file():
        raise BadInput(f"--band {args.band}: give auto, none, or an existing JSON file")
    args.run_dirs = [
        str(d) for d in study_run_dirs(args.run_dirs, args.campaign, args.specimen, args.data)
    ]
    for d in args.run_dirs:
        path = Path(d)
        if not path.is_dir():
            raise BadInput(f"{d}: no such run folder")
        if not (path / "manifest.json").is_file():
            raise BadInput(f"{d}: not a run folder (no manifest.json)")
    sim = args.sim
    if sim not in ("auto", "none") and not Path(sim).is_file():
        raise BadInput(f"--sim {sim}: give auto, none, or an existing JSON file")

    from rig.report.report import summary_path, write_report

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    want_study = args.study or args.campaign is not None or args.specimen is not None
    html = write_report(
        args.run_dirs,
        out=args.out,
        sim=sim,
        cache_dir=args.cache_dir,
        log=log,
        study=True if want_study else None,
        band=args.band,
    )
    summary = json.loads(summary_path(html).read_text(encoding="utf-8"))
    if args.json:
        print(json.dumps(summary))
    else:
        for r in summary["runs"]:
            line = f"{r['run_id']}: {r['status']}"
            if r.get("max_angle_deg") is not None:
                line += (
                    f", max {r['max_angle_deg']:.1f} deg at {r['max_angle_pressure_kPa']:.1f} kPa"
                )
            if r.get("max_abs_dev_pct") is not None:
                line += f", max deviation from sim {r['max_abs_dev_pct']:.1f} %"
            print(line, file=sys.stderr)
        for g in summary.get("groups", []):
            inside = {True: "inside the band", False: "OUTSIDE the band", None: "no band"}
            print(
                f"{g['design_label']}: {len(g['specimens'])} specimen(s), {g['cycles']} "
                f"conditioned cycles, {inside[g['inside_band']]}",
                file=sys.stderr,
            )
        print(f"report: {html}", file=sys.stderr)
    return 0
