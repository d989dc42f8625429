"""Reproduce the paper's simulation results and write simulator/REPRODUCTION.md.

    python -m simulator.reproduce [--workers 2] [--out simulator/REPRODUCTION.md]

With the Design defaults the simulator ships (no tuning here), it runs
  - the Figure 6 sweep: n = 6..12, E = 4..20 MPa, P = 5, 15, 30 kPa, heatmaps over l/w and
    E/mu_r, the optimum per pressure beside the paper's (n = 7, 8, 8; E/mu_r = 100, 100, 142;
    45.4 deg at 30 kPa);
  - the Figure 9 line: n = 8, Shore 70A, 0-25 kPa, its linearity (R^2) beside the
    experiment's 34 deg at 25 kPa;
  - the 70A / 80A / 90A curves (Figure 8), with the largest rubber stretch (ballooning);
  - the blocking force (Figure 10, up to 1.3 N at 25 kPa);
and writes the numbers (reproduction/results.json), the figures (reproduction/*.png) and the
document, rendered from the numbers by simulator.reproduce_doc. Where the model and the paper
disagree the document says so, with the numbers. The sweep's CSV is kept in
reproduction/fig6/ so that a rerun resumes instead of recomputing.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import platform
import subprocess
import sys
import time
from pathlib import Path

from simulator.design import CALIBRATED
from simulator.provenance import core_fingerprint
from simulator.reproduce_doc import render_markdown
from simulator.sweep import (
    FIG6_E_MPA,
    FIG6_N,
    FIG6_PRESSURES_KPA,
    PAPER_OPTIMUM,
    grid_params,
    read_rows,
    real_solve,
    run_sweep,
)

HERE = Path(__file__).resolve().parent
FIG9_PRESSURES_KPA = [2.5 * i for i in range(11)]  # 0 ... 25 kPa
EXPERIMENT_ANGLE_DEG = 34.0  # at 25 kPa, n = 8, Shore 70A (Sect. 5)
EXPERIMENT_PRESSURE_KPA = 25.0
PAPER_BLOCKING_N = 1.3
HARDNESSES = ["70A", "80A", "90A"]
TABLE1_MAX_STRAIN = 0.05  # Table 1's moduli were fitted up to 5 % strain (paper, Sect. 3)


def paper_numbers() -> dict:
    """The paper's numbers the document compares with (stored in results.json)."""
    return {
        "experiment": {
            "angle_deg": EXPERIMENT_ANGLE_DEG,
            "pressure_kPa": EXPERIMENT_PRESSURE_KPA,
            "n": 8,
            "hardness": "70A",
        },
        "blocking_N": PAPER_BLOCKING_N,
        "table1_max_strain": TABLE1_MAX_STRAIN,
        "fig6_optima": {f"{p:g}": o for p, o in PAPER_OPTIMUM.items()},
    }


# --------------------------------------------------------------------------- numbers


def linear_fit(x, y) -> dict:
    """Least squares y = a x + c, its R^2, and the slope through the origin."""
    n = len(x)
    if n < 2:
        return {"slope": None, "intercept": None, "r2": None, "slope_origin": None}
    mx, my = sum(x) / n, sum(y) / n
    sxx = sum((a - mx) ** 2 for a in x)
    sxy = sum((a - mx) * (b - my) for a, b in zip(x, y))
    syy = sum((b - my) ** 2 for b in y)
    slope = sxy / sxx if sxx else float("nan")
    intercept = my - slope * mx
    ss_res = sum((b - (slope * a + intercept)) ** 2 for a, b in zip(x, y))
    r2 = 1.0 - ss_res / syy if syy else float("nan")
    s0 = sum(a * b for a, b in zip(x, y)) / sum(a * a for a in x)
    return {"slope": slope, "intercept": intercept, "r2": r2, "slope_origin": s0}


def _E_of(hardness: str) -> float:
    from simulator.materials import shore_to_E_MPa

    return shore_to_E_MPa(hardness)


def path_table(solve, params, pressures) -> dict:
    t0 = time.perf_counter()
    try:
        res = solve(dict(params), list(pressures))
        error = None
    except Exception as exc:  # noqa: BLE001 - reported in the document, not hidden
        res, error = None, f"{type(exc).__name__}: {exc}"
    pts = list(getattr(res, "points", []) or []) if res is not None else []
    return {
        "params": params,
        "pressure_kPa": [float(p.pressure_kPa) for p in pts],
        "angle_deg": [float(p.angle_deg) for p in pts],
        "max_stretch": [_num(getattr(p, "max_stretch", None)) for p in pts],
        "max_beam_strain": [_num(getattr(p, "max_beam_strain", None)) for p in pts],
        "converged": bool(getattr(res, "converged", False)) if res is not None else False,
        "last_converged_kPa": getattr(res, "last_converged_kPa", None) if res else None,
        "reason": error or (getattr(res, "reason", None) if res is not None else None),
        "dofs": getattr(res, "dofs", None) if res is not None else None,
        "wall_s": time.perf_counter() - t0,
    }


def _num(x):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _at(table, p, key="angle_deg"):
    for q, v in zip(table["pressure_kPa"], table[key]):
        if abs(q - p) < 1e-9:
            return v
    return None


# --------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_fig9(table, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.0, 3.6), dpi=90)
    x, y = table["pressure_kPa"], table["angle_deg"]
    ax.plot(x, y, "o-", color="C0", label="model (n = 8, 70A)")
    fit = linear_fit(x, y)
    if fit["slope"] is not None and math.isfinite(fit["slope"]):
        xs = [0.0, max(x)]
        ax.plot(
            xs,
            [fit["slope"] * v + fit["intercept"] for v in xs],
            "--",
            color="C0",
            lw=0.8,
            label=f"linear fit, R$^2$ = {fit['r2']:.4f}",
        )
    e = EXPERIMENT_ANGLE_DEG
    ax.plot(
        [0, EXPERIMENT_PRESSURE_KPA], [0, e], ":", color="C3", lw=1, label="experiment (linear)"
    )
    ax.errorbar(
        [EXPERIMENT_PRESSURE_KPA],
        [e],
        yerr=[[0.1 * e], [0.1 * e]],
        fmt="s",
        color="C3",
        capsize=4,
        label="experiment 34 deg, +/-10 %",
    )
    ax.set_xlabel("pressure (kPa)")
    ax.set_ylabel("bending angle (deg)")
    ax.set_xlim(0, 26)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Figure 9: angle versus pressure", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_hardness(tables: dict, path: Path) -> Path:
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(7.6, 3.4), dpi=90)
    for i, (h, t) in enumerate(tables.items()):
        a1.plot(t["pressure_kPa"], t["angle_deg"], "o-", ms=3, color=f"C{i}", label=h)
        st = [(p, s) for p, s in zip(t["pressure_kPa"], t["max_stretch"]) if s is not None]
        if st:
            a2.plot(*zip(*st), "o-", ms=3, color=f"C{i}", label=h)
    a1.plot([EXPERIMENT_PRESSURE_KPA], [EXPERIMENT_ANGLE_DEG], "s", color="k", label="exp. 70A")
    a1.set_xlabel("pressure (kPa)")
    a1.set_ylabel("bending angle (deg)")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=7)
    a2.set_xlabel("pressure (kPa)")
    a2.set_ylabel("largest rubber stretch")
    a2.grid(alpha=0.3)
    a2.legend(fontsize=7)
    fig.suptitle("Shore 70A / 80A / 90A, n = 8", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_blocking(rows, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 3.2), dpi=90)
    ax.plot([r[0] for r in rows], [r[1] for r in rows], "o-", label="model (n = 8, 70A)")
    ax.axhline(PAPER_BLOCKING_N, color="C3", ls=":", label="paper: up to 1.3 N at 25 kPa")
    ax.set_xlabel("pressure (kPa)")
    ax.set_ylabel("blocking force (N)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the run


def coarse_to_fine(params: list[dict]) -> list[dict]:
    """Order designs so that a sweep cut short still covers the grid: the paper's optimum
    region (n 7-8, E 5-8 MPa) first, then every other n and E, then the rest."""

    def key(p):
        n, E = int(p["n"]), float(p["E_MPa"])
        if n in (7, 8) and 5.0 <= E <= 8.0:
            return (0, n, E)
        odd = (n % 2) + (int(round(E)) % 2)
        return (1 + odd, n, E)

    return sorted(params, key=key)


def design_defaults() -> dict:
    try:
        from simulator import Design

        return Design().to_dict()
    except Exception as exc:  # noqa: BLE001
        return {"error": f"{type(exc).__name__}: {exc}"}


def _git_revision() -> str | None:
    try:
        return (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                cwd=HERE,
                capture_output=True,
                text=True,
                timeout=10,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        return None


def reproduce(
    out_md: Path,
    fig_dir: Path,
    *,
    solve=None,
    blocking=None,
    workers: int = 2,
    dask=None,
    n_values=None,
    E_values=None,
    progress: bool = True,
    fresh: bool = False,
    time_budget_s: float | None = None,
) -> dict:
    """Run everything, write `out_md` and its figures into `fig_dir`; return the numbers.

    solve(params, pressures) is simulator.sweep's solve signature (default: solve_path);
    blocking(params, pressures) -> [(kPa, N)] (default: simulator.blocking_force; pass False
    to skip it). time_budget_s bounds the sweep; designs it leaves out are
    marked "not computed" and a rerun resumes them. The sweep restarts by itself when the
    simulator's source (its fingerprint) changed since the CSV was written.
    """
    solve = solve or real_solve
    fig_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    results: dict = {
        "design_defaults": design_defaults(),
        "calibration": CALIBRATED,
        "paper": paper_numbers(),
        "timings_s": {},
        "core": {"git_at_start": _git_revision(), "fingerprint": core_fingerprint()},
    }

    # Figure 6
    t0 = time.perf_counter()
    ns = list(n_values or FIG6_N)
    Es = list(E_values or FIG6_E_MPA)
    sweep_dir = fig_dir / "fig6"
    sweep_dir.mkdir(parents=True, exist_ok=True)
    stamp = sweep_dir / "core_fingerprint.txt"
    finger = core_fingerprint() if solve is real_solve else "stand-in"
    if not fresh and stamp.exists() and stamp.read_text().strip() != finger:
        fresh = True  # the simulator changed: old rows are not this model's
        results["fig6_restarted"] = "the simulator's source changed since the CSV was written"
    stamp.write_text(finger + "\n")
    summary = run_sweep(
        coarse_to_fine(grid_params(ns, Es)),
        FIG6_PRESSURES_KPA,
        sweep_dir,
        workers=workers,
        dask=dask,
        solve=solve,
        progress=progress,
        fresh=fresh,
        time_budget_s=time_budget_s,
    )
    results["fig6_missing"] = summary.designs_missing
    results["fig6"] = summary.optimum
    results["fig6_grid"] = {"n": ns, "E_MPa": Es, "designs": len(ns) * len(Es)}
    results["timings_s"]["fig6_sweep"] = summary.wall_s
    results["fig6_run"] = {"designs_run": summary.designs_run, "skipped": summary.designs_skipped}

    # Figure 9 and the hardness curves
    t0 = time.perf_counter()
    tables = {}
    for h in HARDNESSES:
        tables[h] = path_table(solve, {"n": 8, "E_MPa": _E_of(h)}, FIG9_PRESSURES_KPA)
        tables[h]["hardness"] = h
    results["timings_s"]["paths"] = time.perf_counter() - t0
    t70 = tables["70A"]
    results["fig9"] = {**t70, "fit": linear_fit(t70["pressure_kPa"], t70["angle_deg"])}
    results["hardness"] = tables
    plot_fig9(t70, fig_dir / "fig9_angle_vs_pressure.png")
    plot_hardness(tables, fig_dir / "fig8_hardness.png")

    # Figure 10
    results["blocking"] = None
    if blocking is not False:
        blocking = blocking or _blocking_force
        params70 = {"n": 8, "E_MPa": _E_of("70A")}
        t0 = time.perf_counter()
        try:
            rows = [(float(p), float(f)) for p, f in blocking(params70, [0, 5, 10, 15, 20, 25])]
            results["blocking"] = {"rows": rows, "error": None}
            if blocking is _blocking_force:  # the core's fixtures (not a stand-in's)
                from simulator.blocking import DEFAULT_FIXTURE, FIXTURE_TEXT, FIXTURES

                results["blocking"]["fixture"] = (
                    f"assumes the {DEFAULT_FIXTURE} fixture ({FIXTURE_TEXT[DEFAULT_FIXTURE]})"
                )
                results["blocking"]["other_fixtures_25kPa"] = {
                    fx: dict(blocking(params70, [25.0], fixture=fx)).get(25.0)
                    for fx in FIXTURES
                    if fx != DEFAULT_FIXTURE
                }
            plot_blocking(rows, fig_dir / "fig10_blocking_force.png")
        except Exception as exc:  # noqa: BLE001 - reported in the document
            results["blocking"] = {"rows": [], "error": f"{type(exc).__name__}: {exc}"}
        results["timings_s"]["blocking"] = time.perf_counter() - t0

    results["timings_s"]["total"] = time.perf_counter() - t_all
    derive(results, read_rows(summary.csv_path))
    (fig_dir / "results.json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    write_document(results, out_md, fig_dir)
    return results


def _blocking_force(params, pressures, fixture=None):
    from simulator import Design, blocking_force
    from simulator.blocking import DEFAULT_FIXTURE

    return blocking_force(Design(**params), pressures, fixture=fixture or DEFAULT_FIXTURE)


# --------------------------------------------------------------------------- sweep analysis


STRETCH_LIMITS = (1.5, 2.0, 3.0)


def constrained_optima(rows: list[dict], pressures, limits=STRETCH_LIMITS) -> list[dict]:
    """Per pressure and rubber-stretch limit: the best design whose largest rubber stretch
    stays within the limit (a what-if: the model itself has no rupture criterion)."""
    out = []
    for p in pressures:
        ok = [
            r
            for r in rows
            if abs(float(r["pressure_kPa"]) - p) < 1e-9
            and r["converged"] == "true"
            and _num(r["max_stretch"]) is not None
        ]
        for lim in limits:
            adm = [r for r in ok if float(r["max_stretch"]) <= lim]
            best = max(adm, key=lambda r: float(r["angle_deg"])) if adm else None
            out.append(
                {
                    "pressure_kPa": p,
                    "stretch_limit": lim,
                    "admissible": len(adm),
                    "of": len(ok),
                    "n": int(best["n"]) if best else None,
                    "E_MPa": float(best["E_MPa"]) if best else None,
                    "E_over_mu": float(best["E_over_mu"]) if best else None,
                    "angle_deg": float(best["angle_deg"]) if best else None,
                    "max_beam_strain": _num(best["max_beam_strain"]) if best else None,
                }
            )
    return out


def sweep_trends(rows: list[dict], pressures) -> list[dict]:
    """Per pressure: in how many neighbouring (E, E+1) pairs the softer cell bends more,
    and in how many (n, n+1) pairs the smaller n does (both designs reached)."""
    out = []
    for p in pressures:
        ang = {}
        for r in rows:
            if abs(float(r["pressure_kPa"]) - p) < 1e-9 and r["converged"] == "true":
                ang[(int(r["n"]), float(r["E_MPa"]))] = float(r["angle_deg"])
        ns = sorted({k[0] for k in ang})
        Es = sorted({k[1] for k in ang})
        e_pairs = softer = n_pairs = longer = 0
        for n in ns:
            for a, b in zip(Es, Es[1:]):
                if (n, a) in ang and (n, b) in ang:
                    e_pairs += 1
                    softer += ang[(n, a)] > ang[(n, b)]
        for E in Es:
            for a, b in zip(ns, ns[1:]):
                if (a, E) in ang and (b, E) in ang:
                    n_pairs += 1
                    longer += ang[(a, E)] > ang[(b, E)]
        out.append(
            {
                "pressure_kPa": p,
                "E_pairs": e_pairs,
                "softer_more": softer,
                "n_pairs": n_pairs,
                "longer_more": longer,
            }
        )
    return out


def derive(results: dict, rows6: list[dict]) -> dict:
    """The numbers computed from the others (sweep trends, stretch-limited optima, the
    hardness lines): filled in here so that an older results.json renders the same."""
    results["fig6_trends"] = sweep_trends(rows6, FIG6_PRESSURES_KPA)
    results["fig6_constrained"] = constrained_optima(rows6, FIG6_PRESSURES_KPA)
    for t in results["hardness"].values():
        t["fit"] = linear_fit(t["pressure_kPa"], t["angle_deg"])
    return results


def render_context() -> dict:
    """When and where the document is rendered (its only inputs besides the results)."""
    return {
        "now": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "git": _git_revision(),
        "python": platform.python_version(),
        "fingerprint_now": core_fingerprint(),
    }


def document(results: dict, fig_dir: Path, rel: str, context: dict | None = None) -> str:
    """The document's text for results (the study in fig_dir/identify added when run);
    rel: the figure folder as the document links it."""
    study = fig_dir / "identify" / "identify.json"
    if study.exists():  # the identification study is its own command's; shown when run
        results = {**results, "identify": json.loads(study.read_text())}
    continuum = fig_dir / "continuum.json"
    if continuum.exists():  # the model-form study: python -m simulator.continuum's own file
        results = {**results, "continuum": json.loads(continuum.read_text())}
    return render_markdown(results, rel, context or render_context())


def write_document(results: dict, out_md: Path, fig_dir: Path, context=None) -> None:
    out_md.write_text(document(results, fig_dir, _relpath(fig_dir, out_md.parent), context))


def load_results(fig_dir: Path) -> dict:
    """The numbers of fig_dir/results.json and the sweep's CSV, as the document uses them.

    A results.json written before the paper's numbers and the Design's calibration were
    recorded in it takes today's (the constants of this module and design.CALIBRATED)."""
    results = json.loads((fig_dir / "results.json").read_text())
    sweep_dir = fig_dir / "fig6"
    results["fig6"] = json.loads((sweep_dir / "optimum.json").read_text())
    results.setdefault("paper", paper_numbers())
    results.setdefault("calibration", CALIBRATED)
    if "core" not in results:
        stamp = sweep_dir / "core_fingerprint.txt"
        finger = stamp.read_text().strip() if stamp.exists() else None
        results["core"] = {"git_at_start": None, "fingerprint": finger}
    return derive(results, read_rows(sweep_dir / "sweep.csv"))


def render_only(out_md: Path, fig_dir: Path, context: dict | None = None) -> dict:
    """Rewrite the document from fig_dir/results.json and the sweep's CSV (no solving)."""
    results = load_results(fig_dir)
    write_document(results, out_md, fig_dir, context)
    return results


def _relpath(target: Path, start: Path) -> str:
    import os

    return Path(os.path.relpath(target.resolve(), start.resolve())).as_posix()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m simulator.reproduce", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--out", default=str(HERE / "REPRODUCTION.md"), help="the document")
    ap.add_argument("--figures", default=str(HERE / "reproduction"), help="its figure folder")
    ap.add_argument("--workers", type=int, default=2, help="sweep worker processes (2)")
    ap.add_argument("--dask", default=None, help="a dask.distributed scheduler address")
    ap.add_argument("--fresh", action="store_true", help="recompute the sweep, do not resume")
    ap.add_argument("--no-blocking", action="store_true", help="skip the blocking force")
    ap.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="S",
        help="stop the sweep after S seconds (the rest is marked not computed; rerun resumes)",
    )
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="rewrite the document from the figure folder's results.json, solve nothing",
    )
    ap.add_argument(
        "--identify",
        action="store_true",
        help="run the identification study (FIGURES/identify/; --time-budget default 900 s) "
        "and rewrite the document",
    )
    args = ap.parse_args(argv)
    if args.identify:
        from simulator.identify import BUDGET_S, run_identify

        st = run_identify(
            Path(args.figures) / "identify",
            workers=args.workers,
            dask=args.dask,
            fresh=args.fresh,
            time_budget_s=args.time_budget if args.time_budget is not None else BUDGET_S,
            progress=True,
        )
        render_only(Path(args.out), Path(args.figures))
        print(f"wrote {args.out} ({st['timings_s']['total']:.0f} s)", file=sys.stderr)
        return 0
    if args.render_only:
        render_only(Path(args.out), Path(args.figures))
        print(f"wrote {args.out}", file=sys.stderr)
        return 0
    r = reproduce(
        Path(args.out),
        Path(args.figures),
        workers=args.workers,
        dask=args.dask,
        fresh=args.fresh,
        blocking=False if args.no_blocking else None,
        time_budget_s=args.time_budget,
    )
    print(f"wrote {args.out} ({r['timings_s']['total']:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
