"""`softbend fit RUN...`: fit the simulator's uncertain Design fields to measured runs.

By default (--rubber auto) runs that hold the specimen's first loading (a precondition run
or precondition steps) are read as one history through the rubber law (simulator.fit_law:
every step fitted, the Mullins softening and play with the design, the material's creep
with its uncertainty). Otherwise, and with --rubber elastic, from each run folder
(rig.fit_runs.observations_from_runs): the loading steps of the conditioned cycles of a
ramp (precondition steps, and the first cycle of a multi-cycle run without them, are left
out unless --include-precondition / --all-cycles) give angle against calibrator pressure,
each cycle a replicate; the first loading and the unloading steps are kept as reference
views for the interval's discrepancy term; a block run's loading steps give the blocking
force. Each step's calibrator_std_kPa sets its zero band
(simulator.fit.zero_band_kPa). The base design is the runs' own (their manifests must
agree), or --design FILE. simulator.fit does the least squares and the intervals;
--per-specimen fits each specimen on its own and the population (rig.fit_population).
This module reads the arguments and prints.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rig.fit_runs import observations_from_runs  # noqa: F401 - re-exported (tests, scripts)

RUBBER_MODES = {"auto": None, "law": True, "elastic": False}  # observations_from_runs'


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fit",
        help="fit the simulator's uncertain parameters to measured runs",
        description="Fit Design fields (default b_mm) to the runs' angle against calibrator "
        "pressure, and to the blocking force of block runs, by bounded nonlinear least "
        "squares on the FE model: with a precondition among the runs, their whole history "
        "through the rubber law (Mullins softening and play fitted too); else the loading "
        "branches of the conditioned cycles. Prints each value with its 95 % "
        "interval (the cycle as the replicate, plus the material creep's share or a "
        "discrepancy term from the first loading and the unloading branch), the residuals "
        "per step, the correlations and "
        "the lack of fit; says why there is no interval (a cap, a bound, a pair the data "
        "cannot tell apart: then the combination that is identified).",
    )
    p.add_argument("runs", nargs="*", metavar="RUN", help="run folder(s): ramp and/or block runs")
    p.add_argument(
        "--per-specimen",
        action="store_true",
        help="fit each specimen's runs on their own (the runs' specimen ids) and give the "
        "population's mean and s.d. against the manufacturing tolerance band",
    )
    p.add_argument(
        "--specimen",
        action="append",
        default=[],
        metavar="ID",
        help="with --per-specimen: the catalogue's complete ramp/block runs of this specimen "
        "(repeatable)",
    )
    p.add_argument(
        "--campaign",
        metavar="NAME",
        help="with --per-specimen: the complete ramp/block runs of this campaign",
    )
    p.add_argument(
        "--rubber",
        choices=("auto", "law", "elastic"),
        default="auto",
        help="the model: 'law' fits each ramp run's whole history through the rubber law "
        "(simulator.fit_law: Mullins softening and play fitted, the material's creep); "
        "'elastic' the elastic model on the conditioned cycles; auto (default): law when "
        "every ramp run has its precondition steps",
    )
    p.add_argument(
        "--all-cycles",
        action="store_true",
        help="fit every cycle (default: the conditioned ones; a run without precondition "
        "steps leaves its first cycle out)",
    )
    from rig.catalogue import add_data_argument

    add_data_argument(p)
    p.add_argument(
        "--params",
        default="b_mm",
        metavar="LIST",
        help="comma-separated Design fields to fit (default b_mm; fittable: T_mm, b_mm, "
        "t_mm, g_mm, E_MPa, mu_MPa)",
    )
    p.add_argument(
        "--bounds",
        default="",
        metavar="KEY=LO:HI,...",
        help="bounds per parameter, e.g. b_mm=1.2:1.9 (default: the plausible ranges of "
        "simulator.fit.DEFAULT_BOUNDS)",
    )
    p.add_argument("--design", metavar="FILE", help="base design TOML (default: the runs')")
    p.add_argument(
        "--fixture",
        default="pinned",
        help="how the block runs held the tip: pinned (default), clamped or contact "
        "(simulator.blocking)",
    )
    p.add_argument("--out", metavar="FITTED.toml", help="write the fitted Design as TOML here")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    g.add_argument("--dask", metavar="ADDRESS", help="a dask.distributed scheduler address")
    p.add_argument(
        "--include-precondition",
        action="store_true",
        help="use the precondition steps too (steps.csv phase 'precondition', and runs of "
        "kind precondition as ramps); by default they are left out",
    )
    p.add_argument("--json", action="store_true", help="print one JSON document on stdout")
    p.set_defaults(func=run)


def parse_bounds(text: str) -> dict[str, tuple[float, float]]:
    from rig.errors import BadInput

    out = {}
    for part in filter(None, (s.strip() for s in text.split(","))):
        key, sep, rng = part.partition("=")
        lo, sep2, hi = rng.partition(":")
        try:
            if not (sep and sep2):
                raise ValueError
            out[key.strip()] = (float(lo), float(hi))
        except ValueError:
            raise BadInput(f"--bounds: cannot read {part!r} (give KEY=LO:HI)") from None
    return out


def run(args) -> int:
    from rig.errors import BadInput, RunFailed
    from simulator import Design, DesignError
    from simulator.fit import (
        DEFAULT_BOUNDS,
        FitError,
        check_setup,
        design_toml,
        screen_pressures,
    )
    from simulator.fit_law import fit_specimen

    names = [s.strip() for s in args.params.split(",") if s.strip()]
    bounds = {
        **{k: DEFAULT_BOUNDS[k] for k in names if k in DEFAULT_BOUNDS},
        **parse_bounds(args.bounds),
    }
    extra = sorted(set(bounds) - set(names))
    if extra:
        raise BadInput(f"--bounds names {', '.join(extra)}, not among --params")
    from simulator import FIXTURES

    if args.fixture not in FIXTURES:
        raise BadInput(f"--fixture must be one of {', '.join(FIXTURES)}, got {args.fixture!r}")
    if args.workers is not None and args.workers < 1:
        raise BadInput("--workers must be at least 1")
    for d in args.runs:
        if not Path(d).is_dir():
            raise BadInput(f"{d}: no such run folder")
    if (args.specimen or args.campaign) and not args.per_specimen:
        raise BadInput("--specimen and --campaign go with --per-specimen")
    if args.per_specimen:
        return run_per_specimen(args, names, bounds)
    if not args.runs:
        raise BadInput("give the run folder(s) to fit (or --per-specimen --specimen ID)")
    obs, run_design, notes = observations_from_runs(
        args.runs,
        getattr(args, "include_precondition", False),
        args.all_cycles,
        rubber_law=RUBBER_MODES[getattr(args, "rubber", "auto")],
    )
    try:
        if args.design:
            base = Design.from_toml(args.design)
        else:
            base = Design.from_dict(run_design) if run_design else Design()
    except DesignError as exc:
        raise BadInput(str(exc)) from None
    if args.out and not Path(args.out).resolve().parent.is_dir():
        raise BadInput(f"--out {args.out}: its folder does not exist")
    screened, _, warnings = screen_pressures(obs)
    try:
        check_setup(base, names, {k: bounds.get(k, (0.0, 0.0)) for k in names}, screened)
    except FitError as exc:
        raise BadInput(str(exc)) from None
    for n in notes:
        print(f"softbend fit: {n}", file=sys.stderr)
    for w in warnings:
        print(f"softbend fit: warning: {w}", file=sys.stderr)
    try:
        res = fit_specimen(
            base,
            obs,
            names,
            bounds,
            workers=args.workers or 1,
            dask=args.dask,
            fixture=args.fixture,
            progress=lambda msg: print(f"softbend fit: {msg}", file=sys.stderr, flush=True),
        )
    except FitError as exc:
        raise BadInput(str(exc)) from None
    doc = res.to_dict()
    if args.out:
        header = (
            f"softbend fit of {', '.join(names)} to {len(args.runs)} run(s): "
            + ", ".join(
                f"{k} = {v.value:.5g}"
                + (
                    f" (95 % {v.ci95[0]:.5g} .. {v.ci95[1]:.5g})"
                    if v.ci95
                    else " (not identifiable)"
                )
                for k, v in res.params.items()
            )
            + f"; rms {res.rms_deg if res.rms_deg is not None else float('nan'):.3g} deg"
        )
        Path(args.out).write_text(design_toml(res.design, header))
        doc["out"] = str(args.out)
    if args.json:
        print(json.dumps(doc))
    else:
        print_human(res)
    if any(r["model"] is None for r in res.residuals):
        raise RunFailed("the model did not reach every measured point at the fitted values")
    return 0


def run_per_specimen(args, names, bounds) -> int:
    """`--per-specimen`: each specimen's fit and the population (rig.fit_population)."""
    from rig.catalogue import data_dir_from
    from rig.errors import BadInput
    from rig.fit_population import fit_per_specimen, runs_by_specimen, runs_from_catalogue
    from simulator import Design, DesignError

    dirs = [Path(d) for d in args.runs]
    if args.specimen or args.campaign:
        specimens = [s.strip() for item in args.specimen for s in item.split(",") if s.strip()]
        dirs += runs_from_catalogue(
            data_dir_from(args.data),
            specimens,
            args.campaign,
            with_precondition=getattr(args, "rubber", "auto") != "elastic",
        )
    if not dirs:
        raise BadInput("--per-specimen: give run folders, --specimen ID or --campaign NAME")
    if args.include_precondition:
        raise BadInput("--per-specimen fits conditioned cycles; leave out --include-precondition")
    if args.out:
        raise BadInput("--out writes one fitted design; not with --per-specimen")
    try:
        base = Design.from_toml(args.design) if args.design else None
    except DesignError as exc:
        raise BadInput(str(exc)) from None
    groups = runs_by_specimen(dict.fromkeys(dirs))
    doc = fit_per_specimen(
        groups,
        names,
        bounds,
        base=base,
        workers=args.workers or 1,
        dask=args.dask,
        fixture=args.fixture,
        all_cycles=args.all_cycles,
        rubber_law=RUBBER_MODES[getattr(args, "rubber", "auto")],
        progress=lambda m: print(f"softbend fit: {m}", file=sys.stderr, flush=True),
    )
    if args.json:
        print(json.dumps(doc))
    else:
        print_population(doc, names)
    return 0


def print_population(doc: dict, names) -> None:
    print(f"{'specimen':>16} {'parameter':>10} {'value':>10} {'95 % interval':>24}")
    for sid, d in doc["specimens"].items():
        for k in names:
            v = d["params"][k]
            ci = f"{v['ci95'][0]:.5g} .. {v['ci95'][1]:.5g}" if v["ci95"] else "no interval"
            print(f"{sid:>16} {k:>10} {v['value']:10.5g} {ci:>24}")
            if v["why_not"]:
                print(f"{'':>16} {'':>10} {v['why_not']}")
    for k, pop in doc["population"].items():
        band = pop.get("band")
        head = f"population {k}: {pop['n']} specimen(s)"
        if "sd" in pop:
            head += (
                f", mean {pop['mean']:.5g} (95 % {pop['mean_ci95'][0]:.5g} .. "
                f"{pop['mean_ci95'][1]:.5g}), s.d. {pop['sd']:.3g} (95 % {pop['sd_ci95'][0]:.3g}"
                f" .. {pop['sd_ci95'][1]:.3g})"
            )
        if band:
            head += f"; drawing {pop['nominal']:.4g}, band {band[0]:.4g} .. {band[1]:.4g}"
        print(head)
        print(f"  {pop['verdict']}")
        if pop.get("outside_band"):
            print(f"  outside the band: {', '.join(pop['outside_band'])}")
        if pop.get("left_out"):
            print(f"  {pop['left_out']}")


def print_human(res) -> None:
    if res.model != "elastic":
        fixed = res.rubber.get("fixed", {})
        creep = fixed.get("creep_fraction", {})
        print(
            f"model: {res.model} (simulator.fit_law): the elastic path at the rubber's "
            f"effective pressure; creep fraction {creep.get('value', float('nan')):g} "
            f"+/- {creep.get('u95') or 0:g} the material's"
        )
    print(f"{'parameter':>10} {'value':>10} {'95 % interval':>24}  bounds")
    for k, v in res.params.items():
        ci = f"{v.ci95[0]:.5g} .. {v.ci95[1]:.5g}" if v.ci95 else "not identifiable"
        print(f"{k:>10} {v.value:10.5g} {ci:>24}  {v.bounds[0]:g}..{v.bounds[1]:g}")
        if v.why_not:
            print(f"{'':>10} no interval: {v.why_not}")
        elif v.sampling_half is not None:
            shifts = ", ".join(f"{w} {s:+.4g}" for w, s in v.view_shifts.items())
            print(
                f"{'':>10} half-width {v.sampling_half:.3g} from the {res.replicates} "
                f"{res.replicate}s + {v.discrepancy_half or 0:.3g} discrepancy"
                + (f" (fitting instead: {shifts})" if shifts else "")
            )
    for k, v in res.rubber.get("fitted", {}).items():
        ci = f"{v['ci95'][0]:.4g} .. {v['ci95'][1]:.4g}" if v["ci95"] else "no interval"
        print(
            f"{'rubber':>10} {k} {v['value']:.4g} (95 % {ci})"
            + (f": {v['why_not']}" if v["why_not"] else "")
        )
    if res.no_interval:
        print(f"no interval: {res.no_interval}")
    for cb in res.combinations:
        idf, nid = cb["identified"], cb["not_identified"]
        ci = f"{idf['ci95'][0]:.5g} .. {idf['ci95'][1]:.5g}" if idf["ci95"] else "no interval"
        print(
            f"identified: {idf['combination']} = {idf['value']:.5g} (95 % {ci}); not "
            f"identified: the direction {nid['direction']} ({nid['std_ratio']:.3g} x less "
            f"constrained; correlation {cb['correlation']:+.3f})"
        )
    lof = res.lack_of_fit
    if lof:
        print(
            f"lack of fit: {'systematic' if lof['systematic'] else 'not systematic'} "
            f"({lof['test']}: {lof['statistic']:.3g}, p {lof['p']:.2g}); {lof['pattern']}"
        )
    if len(res.correlations) > 1:
        names = list(res.correlations)
        print(
            "correlations: "
            + "; ".join(
                f"{a}-{b} {res.correlations[a][b]:+.3f}"
                for i, a in enumerate(names)
                for b in names[i + 1 :]
            )
        )
    width = max([len(r["label"]) for r in res.residuals] + [4])
    law = any("effective_pressure_kPa" in r for r in res.residuals)
    print(
        f"{'step':>{width}} {'quantity':>9} {'P kPa':>7} "
        + (f"{'P eff':>7} " if law else "")
        + f"{'measured':>9} {'model':>9} {'residual':>9}"
    )
    for r in res.residuals:
        m = "-" if r["model"] is None else f"{r['model']:.3f}"
        e = "-" if r["residual"] is None else f"{r['residual']:+.3f}"
        q = r.get("effective_pressure_kPa")
        print(
            f"{r['label']:>{width}} {r['quantity']:>9} {r['pressure_kPa']:7.2f} "
            + ((f"{q:7.2f} " if q is not None else f"{'-':>7} ") if law else "")
            + f"{r['measured']:9.3f} {m:>9} {e:>9}"
        )
    if law:
        print("P eff: the pressure the elastic specimen feels (the rubber law's), the model's")
    for w in res.warnings:
        print(f"left out: {w}")
    rms = [f"{res.rms_deg:.3f} deg" if res.rms_deg is not None else None]
    rms.append(f"{res.rms_N:.4f} N" if res.rms_N is not None else None)
    print(f"rms {', '.join(x for x in rms if x)}; {res.evaluations} model solves; {res.message}")
