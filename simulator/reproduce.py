"""Reproduce the paper's simulation results and write simulator/REPRODUCTION.md.

    python -m simulator.reproduce [--workers 2] [--out simulator/REPRODUCTION.md]

With the Design defaults the simulator ships (no tuning here), it runs
  - the Figure 6 sweep: n = 6..12, E = 4..20 MPa, P = 5, 15, 30 kPa, heatmaps over l/w and
    E/mu_r, the optimum per pressure beside the paper's (n = 7, 8, 8; E/mu_r = 100, 100, 142;
    45.4 deg at 30 kPa);
  - the Figure 9 line: n = 8, Shore 70A, 0-25 kPa, its linearity (R^2) beside the
    experiment's 34 deg at 25 kPa;
  - the 70A / 80A / 90A curves (Figure 8), with the largest rubber stretch (ballooning);
  - the blocking force (Figure 10, up to 1.3 N at 25 kPa), if the simulator offers it;
and writes the document with its figures (reproduction/*.png). Where the model and the paper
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

from simulator.sweep import (
    FIG6_E_MPA,
    FIG6_N,
    FIG6_PRESSURES_KPA,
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

MY_FILES = {"sweep.py", "bench.py", "reproduce.py"}


def core_fingerprint() -> str:
    """A hash of the simulator's own source (not the sweep/bench/reproduce scripts)."""
    import hashlib

    h = hashlib.sha256()
    for path in sorted(HERE.glob("*.py")):
        if path.name not in MY_FILES:
            h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:16]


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
    blocking(params, pressures) -> [(kPa, N)] (default: simulator.blocking_force, if any;
    pass False to skip it). time_budget_s bounds the sweep; designs it leaves out are
    marked "not computed" and a rerun resumes them. The sweep restarts by itself when the
    simulator's source (its fingerprint) changed since the CSV was written.
    """
    solve = solve or real_solve
    fig_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    results: dict = {
        "design_defaults": design_defaults(),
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
    rows6 = read_rows(summary.csv_path)
    results["fig6_trends"] = sweep_trends(rows6, FIG6_PRESSURES_KPA)
    results["fig6_constrained"] = constrained_optima(rows6, FIG6_PRESSURES_KPA)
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

    # Figure 10 (optional)
    results["blocking"] = None
    if blocking is not False:
        if blocking is None:
            try:
                from simulator import blocking_force

                def blocking(params, pressures):
                    from simulator import Design

                    return blocking_force(Design(**params), pressures)

            except ImportError:
                blocking = None
        if blocking is not None:
            t0 = time.perf_counter()
            try:
                rows = [
                    (float(p), float(f))
                    for p, f in blocking({"n": 8, "E_MPa": _E_of("70A")}, [0, 5, 10, 15, 20, 25])
                ]
                results["blocking"] = {"rows": rows, "error": None}
                plot_blocking(rows, fig_dir / "fig10_blocking_force.png")
            except Exception as exc:  # noqa: BLE001 - reported in the document
                results["blocking"] = {"rows": [], "error": f"{type(exc).__name__}: {exc}"}
            results["timings_s"]["blocking"] = time.perf_counter() - t0

    results["timings_s"]["total"] = time.perf_counter() - t_all
    (fig_dir / "results.json").write_text(json.dumps(results, indent=1, default=str) + "\n")
    out_md.write_text(render_markdown(results, out_md, fig_dir))
    return results


# --------------------------------------------------------------------------- the document


def _short(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return v


def _core_readme() -> str:
    try:
        return (HERE / "README.md").read_text()
    except OSError:
        return ""


def core_parameter_notes() -> str:
    """The '## Parameters ...' section of simulator/README.md (the core's own account)."""
    text = _core_readme()
    start = text.find("\n## Parameters")
    if start < 0:
        return ""
    body = text[start + 1 :].split("\n", 1)[1] if "\n" in text[start + 1 :] else ""
    end = body.find("\n## ")
    body = body if end < 0 else body[:end]
    return "\n".join("> " + line if line else ">" for line in body.strip().splitlines())


def core_calibrated_on_34() -> bool:
    notes = core_parameter_notes()
    return "calibrated" in notes and "34 deg" in notes


def reason_class(reason: str | None) -> str:
    """A failure reason of the simulator in a few words."""
    r = reason or ""
    if r.startswith("error:"):
        return r[:80]
    if r.startswith("limit point"):
        return "limit point (tangent stiffness vanished or response rate blew up)"
    if "tangent still stiff" in r or "no converged equilibrium" in r:
        return "Newton stopped converging with the tangent still stiff (a solver failure)"
    return r[:80] or "?"


def _pct(k, n) -> str:
    return f"{100 * k / n:.0f} % of {n}" if n else "-"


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


def _f(x, fmt=".1f", none="-"):
    return none if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def render_markdown(r: dict, out_md: Path, fig_dir: Path) -> str:
    rel = _relpath(fig_dir, out_md.parent)
    L: list[str] = []
    w = L.append
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    w("# Reproducing Pan et al. (2020) with the softbend simulator")
    w("")
    w(
        f"Generated by `python -m simulator.reproduce` on {now} (git {_git_revision() or '?'}, "
        f"Python {platform.python_version()}); do not edit by hand. Total run time "
        f"{r['timings_s']['total']:.0f} s. Numbers in `{rel}/results.json`."
    )
    w("")
    core = r.get("core") or {}
    if core:
        w(
            f"Simulator core: git {core.get('git_at_start') or '(not recorded)'} when the run "
            "started, "
            f"source fingerprint {core.get('fingerprint') or '?'} (simulator/*.py without the "
            f"sweep, bench and reproduce scripts; now {core_fingerprint()})."
        )
        w("")
    w("## Design parameters (the simulator's defaults, no tuning here)")
    w("")
    d = r["design_defaults"]
    if "error" in d:
        w(f"**The simulator's Design could not be built: {d['error']}.**")
    else:
        w("| parameter | value |")
        w("| --- | --- |")
        for k, v in d.items():
            w(f"| {k} | {_short(v)} |")
        w("")
        calib = core_parameter_notes()
        if calib:
            w("The simulator's own account of these choices (quoted from `simulator/README.md`):")
            w("")
            w(calib)
            w("")
        w(
            "Everything below is computed with this one parameter set and no further tuning; "
            "only n and E (or the hardness) change."
        )
    w("")

    # ---- Figure 6
    f6 = r["fig6"]
    g = r["fig6_grid"]
    w("## Figure 6: the n x E sweep")
    w("")
    w(
        f"{g['designs']} designs (n = {min(g['n'])}..{max(g['n'])}, E = {min(g['E_MPa']):g}.."
        f"{max(g['E_MPa']):g} MPa), pressures 5, 15, 30 kPa, "
        f"{r['timings_s']['fig6_sweep']:.0f} s ({r['fig6_run']['designs_run']} designs solved "
        f"in this run, {r['fig6_run']['skipped']} taken from the CSV). l/w = m L / (2 pi n R), "
        "E/mu_r with mu_r = 0.05 MPa. Grey cells with a red x did not reach the pressure "
        "(limit point or no convergence); the star is the model's optimum among the designs "
        "that did, the red circle the paper's."
    )
    w("")
    w(
        "| P (kPa) | designs reached | model optimum n (l/w) | model E/mu_r (E MPa) | "
        "model max angle | paper n (l/w) | paper E/mu_r | paper max angle | caveat |"
    )
    w("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    disagreements = []
    agreements = []
    grid6 = f6.get("grid") or {}
    for e in f6["pressures"]:
        m, p = e["model"], e["paper"] or {}
        cav = []
        if m and m["next_to_failed"]:
            cav.append("next to a failed design")
        if m and m["on_grid_edge"]:
            cav.append("on the grid edge")
        if m:
            w(
                f"| {e['pressure_kPa']:g} | {e['designs_reached']}/{e['designs']} | {m['n']} "
                f"({m['l_over_w']:.2f}) | {m['E_over_mu']:g} ({m['E_MPa']:g}) | "
                f"{m['angle_deg']:.1f} deg | {p.get('n', '-')} ({_f(p.get('l_over_w'), '.2f')}) "
                f"| {_f(p.get('E_over_mu'), 'g')} | {_f(p.get('angle_deg'))} | "
                f"{', '.join(cav) or '-'} |"
            )
        else:
            w(f"| {e['pressure_kPa']:g} | 0/{e['designs']} | no design reached it | | | | | | |")
        if m and p:
            if m["n"] == p["n"]:
                agreements.append(
                    f"at {e['pressure_kPa']:g} kPa the best n is {m['n']} in both "
                    f"(l/w {m['l_over_w']:.2f})"
                )
            if abs(m["E_over_mu"] - p["E_over_mu"]) <= 20:
                agreements.append(
                    f"at {e['pressure_kPa']:g} kPa the best E/mu_r is {m['E_over_mu']:g} "
                    f"(E = {m['E_MPa']:g} MPa), the paper's {p['E_over_mu']:g}"
                    + (" (within one grid step)" if m["E_over_mu"] != p["E_over_mu"] else "")
                )
            if m["n"] != p["n"]:
                disagreements.append(
                    f"at {e['pressure_kPa']:g} kPa the model's best n is {m['n']} "
                    f"(l/w {m['l_over_w']:.2f}), the paper's {p['n']} (l/w {p['l_over_w']:.2f})"
                )
            if abs(m["E_over_mu"] - p["E_over_mu"]) > 20:
                disagreements.append(
                    f"at {e['pressure_kPa']:g} kPa the model's best E/mu_r is "
                    f"{m['E_over_mu']:g} (E = {m['E_MPa']:g} MPa), the paper's {p['E_over_mu']:g}"
                )
            if p.get("angle_deg") and abs(m["angle_deg"] - p["angle_deg"]) > 0.1 * p["angle_deg"]:
                disagreements.append(
                    f"the largest angle at {e['pressure_kPa']:g} kPa is {m['angle_deg']:.1f} deg, "
                    f"the paper's {p['angle_deg']:g} deg "
                    f"({100 * (m['angle_deg'] / p['angle_deg'] - 1):+.0f} %)"
                )
        elif p and not m:
            disagreements.append(f"no design reached {e['pressure_kPa']:g} kPa")
        if m and m["on_grid_edge"]:
            ns6, Es6 = grid6.get("n") or [], grid6.get("E_MPa") or []
            axes = []
            if ns6 and m["n"] in (min(ns6), max(ns6)):
                axes.append(f"n (n = {m['n']}, l/w {m['l_over_w']:.2f})")
            if Es6 and m["E_MPa"] in (min(Es6), max(Es6)):
                axes.append(f"E (E = {m['E_MPa']:g} MPa, E/mu_r {m['E_over_mu']:g})")
            disagreements.append(
                f"at {e['pressure_kPa']:g} kPa the model's optimum lies on the edge of the "
                f"grid in {' and '.join(axes) or 'one axis'}, the paper's inside it: along "
                f"{'those axes' if len(axes) > 1 else 'that axis'} the model has no interior "
                "optimum within the grid"
            )
    w("")
    cons = r.get("fig6_constrained") or []
    if cons:
        w(
            "What if the rubber may stretch only so far? The model has no rupture or "
            "ballooning criterion, and the unconstrained optimum can sit where the rubber "
            "stretches several-fold. Best design among those whose largest rubber stretch "
            "stays within a limit (a what-if, not a tuned result):"
        )
        w("")
        w(
            "| P (kPa) | stretch limit | admissible designs | n | E/mu_r (E MPa) | angle | "
            "max beam strain |"
        )
        w("| --- | --- | --- | --- | --- | --- | --- |")
        for c in cons:
            if c["n"] is None:
                w(
                    f"| {c['pressure_kPa']:g} | {c['stretch_limit']:g} | 0/{c['of']} | - | - | "
                    "- | - |"
                )
                continue
            w(
                f"| {c['pressure_kPa']:g} | {c['stretch_limit']:g} | {c['admissible']}/{c['of']}"
                f" | {c['n']} | {c['E_over_mu']:g} ({c['E_MPa']:g}) | {c['angle_deg']:.1f} deg |"
                f" {_f(c['max_beam_strain'], '.2f')} |"
            )
        w("")
    trends = r.get("fig6_trends") or []
    if trends:
        w(
            "Trends among the designs that reached each pressure (share of neighbouring "
            "pairs in which the angle is larger for the softer cell, and for the smaller n, "
            "i.e. the longer cell):"
        )
        w("")
        w("| P (kPa) | softer E bends more | smaller n (larger l/w) bends more |")
        w("| --- | --- | --- |")
        for t in trends:
            w(
                f"| {t['pressure_kPa']:g} | {_pct(t['softer_more'], t['E_pairs'])} | "
                f"{_pct(t['longer_more'], t['n_pairs'])} |"
            )
        w("")
    missing = f6.get("designs_missing") or []
    if missing:
        cells = ", ".join("({}, {:g})".format(m["n"], m["E_MPa"]) for m in missing[:20])
        w(
            f"**{len(missing)} of {g['designs']} designs were not computed** within this run's "
            f"time budget (n, E MPa: {cells}{' ...' if len(missing) > 20 else ''}); they are "
            "marked ? in the heatmaps, and the optima above are over the computed designs "
            "only. Rerunning the script resumes the sweep."
        )
        w("")
        disagreements.append(
            f"{len(missing)} of the {g['designs']} Figure 6 designs are missing (not computed in "
            "time), so the optima may be elsewhere"
        )
    if r.get("fig6_restarted"):
        w(f"(The sweep was recomputed: {r['fig6_restarted']}.)")
        w("")
    for e in f6["pressures"]:
        w(f"![P = {e['pressure_kPa']:g} kPa]({rel}/fig6/heatmap_{e['pressure_kPa']:g}kPa.png)")
    w("")
    for e in f6["pressures"]:
        if e["failed"]:
            lasts = [f["last_converged_kPa"] for f in e["failed"] if f["last_converged_kPa"]]
            counts: dict[str, int] = {}
            for f in e["failed"]:
                c = reason_class(f["reason"])
                counts[c] = counts.get(c, 0) + 1
            reasons = [f"{v} x {k}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])]
            cells = ", ".join("({}, {:g})".format(f["n"], f["E_MPa"]) for f in e["failed"][:12])
            more = " ..." if len(e["failed"]) > 12 else ""
            lo = _f(min(lasts) if lasts else None, ".3g")
            hi = _f(max(lasts) if lasts else None, ".3g")
            span = lo if lo == hi else f"{lo}-{hi}"
            w(
                f"- {e['pressure_kPa']:g} kPa: {len(e['failed'])} designs did not reach it "
                f"(n, E MPa: {cells}{more}); last converged {span} kPa; "
                f"reasons: {'; '.join(reasons)}."
            )
    w("")

    # ---- Figure 9
    f9 = r["fig9"]
    fit = f9["fit"]
    a25 = _at(f9, EXPERIMENT_PRESSURE_KPA)
    w("## Figure 9: angle versus pressure (n = 8, Shore 70A, 0-25 kPa)")
    w("")
    w(f"![Figure 9]({rel}/fig9_angle_vs_pressure.png)")
    w("")
    w("| P (kPa) | " + " | ".join(f"{p:g}" for p in f9["pressure_kPa"]) + " |")
    w("| --- |" + " --- |" * len(f9["pressure_kPa"]))
    w("| angle (deg) | " + " | ".join(f"{a:.2f}" for a in f9["angle_deg"]) + " |")
    w("| max stretch | " + " | ".join(_f(s, ".3f") for s in f9["max_stretch"]) + " |")
    w("| max beam strain | " + " | ".join(_f(s, ".3f") for s in f9["max_beam_strain"]) + " |")
    w("")
    if not f9["converged"]:
        w(f"**The path stopped at {_f(f9['last_converged_kPa'], 'g')} kPa ({f9['reason']}).**")
        w("")
    half = _at(f9, 12.5)
    if fit["r2"] is not None and half and a25 is not None:
        w(
            f"Bending rate: {half / 12.5:.3f} deg/kPa over 0-12.5 kPa, "
            f"{(a25 - half) / 12.5:.3f} deg/kPa over 12.5-25 kPa "
            f"({100 * ((a25 - half) / half - 1):+.0f} %): "
            + (
                "convex, the rate grows with pressure."
                if a25 - half > 1.05 * half
                else "close to linear."
            )
        )
        w("")
    if fit["r2"] is not None:
        w(
            f"Linear fit: angle = {fit['slope']:.3f} deg/kPa x P {fit['intercept']:+.2f} deg, "
            f"R^2 = {fit['r2']:.4f} (through the origin: {fit['slope_origin']:.3f} deg/kPa). "
            f"The experiment: about {EXPERIMENT_ANGLE_DEG:g} deg at 25 kPa "
            f"({EXPERIMENT_ANGLE_DEG / EXPERIMENT_PRESSURE_KPA:.2f} deg/kPa), linear; the "
            "paper's simulation within 10 % of it."
        )
    if a25 is not None:
        dev = 100 * (a25 / EXPERIMENT_ANGLE_DEG - 1)
        w("")
        if core_calibrated_on_34():
            why = (
                "The simulator's one calibrated parameter (b, see above) was fitted on exactly "
                "this number, so closeness here is by construction, not a prediction"
            )
        else:
            why = (
                "If the simulator's one calibrated parameter was fitted on this number, this "
                "agreement is by construction, not a prediction"
            )
        w(
            f"Model at 25 kPa: **{a25:.1f} deg**, {dev:+.1f} % from the experiment's 34 deg "
            f"({'within' if abs(dev) <= 10 else 'outside'} the paper's 10 %). {why}; the "
            "shape of the line (its linearity) and everything else in this document are "
            "predictions."
        )
        if abs(dev) > 10:
            disagreements.append(
                f"at 25 kPa (n = 8, 70A) the model bends {a25:.1f} deg, the experiment 34 deg "
                f"({dev:+.0f} %)"
            )
    if fit["r2"] is not None and fit["r2"] < 0.99:
        disagreements.append(
            f"the 70A angle-pressure line is less linear than the paper reports (R^2 = "
            f"{fit['r2']:.3f})"
        )
    w("")

    # ---- hardness
    w("## Figure 8: Shore 70A, 80A, 90A (n = 8)")
    w("")
    w(f"![hardness]({rel}/fig8_hardness.png)")
    w("")
    w(
        "| hardness | E (MPa) | angle at 25 kPa | slope (deg/kPa) | R^2 | max stretch at 25 kPa | "
        "max beam strain at 25 kPa | reached |"
    )
    w("| --- | --- | --- | --- | --- | --- | --- | --- |")
    prev = None
    monotone = True
    for h, t in r["hardness"].items():
        ft = linear_fit(t["pressure_kPa"], t["angle_deg"])
        a = _at(t, 25.0)
        if prev is not None and a is not None and a > prev:
            monotone = False
        prev = a if a is not None else prev
        w(
            f"| {h} | {t['params']['E_MPa']:.2f} | {_f(a)} deg | {_f(ft['slope'], '.3f')} | "
            f"{_f(ft['r2'], '.4f')} | {_f(_at(t, 25.0, 'max_stretch'), '.3f')} | "
            f"{_f(_at(t, 25.0, 'max_beam_strain'), '.3f')} | "
            f"{'25 kPa' if t['converged'] else _f(t['last_converged_kPa'], 'g') + ' kPa'} |"
        )
    w("")
    w(
        "The paper shows photographs only (Figure 8): 70A bends most and balloons, 80A and "
        "90A bend less and ballooning is suppressed. "
        + (
            "The model orders the three the same way (softer cells bend more)."
            if monotone
            else "The model does NOT order the three as the paper does (a harder hardness "
            "bends more)."
        )
        + " The largest rubber stretch is the model's measure of ballooning; with the tube's "
        "triangles spanning whole cells the rubber cannot bulge between the beams, so the "
        "local ballooning the paper photographs is outside this model."
    )
    if not monotone:
        disagreements.append("the hardness order of the bending angle differs from Figure 8")
    w("")

    # ---- blocking force
    b = r.get("blocking")
    w("## Figure 10: blocking force (n = 8, Shore 70A)")
    w("")
    if b is None:
        w("Not computed (the simulator offers no blocking_force).")
    elif b["error"]:
        w(f"**blocking_force failed: {b['error']}.**")
        disagreements.append(f"the blocking force could not be computed ({b['error'][:80]})")
    else:
        fmax = max(f for _, f in b["rows"]) if b["rows"] else None
        w(f"![blocking]({rel}/fig10_blocking_force.png)")
        w("")
        w("| P (kPa) | " + " | ".join(f"{p:g}" for p, _ in b["rows"]) + " |")
        w("| --- |" + " --- |" * len(b["rows"]))
        w("| force (N) | " + " | ".join(f"{f:.3f}" for _, f in b["rows"]) + " |")
        w("")
        if fmax is not None:
            dev = 100 * (fmax / PAPER_BLOCKING_N - 1)
            w(f"Largest force {fmax:.2f} N against the paper's 1.3 N ({dev:+.0f} %).")
            if abs(dev) > 25:
                disagreements.append(
                    f"the blocking force at 25 kPa is {fmax:.2f} N, the paper's 1.3 N "
                    f"({dev:+.0f} %)"
                )
    w("")

    # ---- disagreements
    w("## Where the model and the paper agree")
    w("")
    if agreements:
        for a_ in agreements:
            w(f"- {a_[0].upper()}{a_[1:]}.")
    else:
        w("- Nowhere in the Figure 6 optima (n exact, E/mu_r within 20).")
    w("")
    w("## Where the model and the paper disagree")
    w("")
    if disagreements:
        for s in disagreements:
            w(f"- {s[0].upper()}{s[1:]}.")
    else:
        w("- Nowhere beyond the tolerances used here (n exact, E/mu_r within 20, angles 10 %).")
    w("")
    w(EXPLANATION)
    w("")
    w("## How this was made")
    w("")
    t = r["timings_s"]
    w(
        f"Sweep {t['fig6_sweep']:.0f} s, the three hardness paths {t['paths']:.0f} s"
        + (f", blocking force {t['blocking']:.0f} s" if "blocking" in t else "")
        + f", total {t['total']:.0f} s. Regenerate with `python -m simulator.reproduce` "
        "(add `--fresh` to recompute the sweep instead of resuming its CSV)."
    )
    w("")
    return "\n".join(L)


EXPLANATION = """\
Why the two can differ, and what is known about it:

- **No interior optimum in this model at higher pressure.** With linear elastic cells and a
  Neo-Hookean tube that never ruptures, softer cells (smaller E/mu_r) and longer cells
  (smaller n, larger l/w) let the tube expand more in the hoop direction, and the NPR/PPR
  halves turn more of that into differential axial strain: the trends table above shows in
  how many neighbouring pairs this holds. The best design then sits on the edge of the grid,
  where the rubber stretches several-fold and the beams' fibre strains pass 100 %; nothing in
  the model stops it (no rupture, no contact between beams, no strain limit). The paper's
  optima lie inside the grid (E/mu_r 100-142, n 7-8). The paper does not say what limits its
  sweep; plausible causes are Abaqus runs that stopped before the target pressure (excessive
  distortion or a limit point) being read as small angles, or its shell elements' bending
  stiffness across whole cells. The stretch-limit table shows how the optimum moves toward
  stiffer cells when extreme ballooning is excluded; it is a what-if, not a calibration.
- **The paper's unknowns.** The tube wall T, beam width b, radial thickness t and gap g are
  not in the paper's text (its Table 2 lost its column names). The angle, and where the
  strains become extreme, depend strongly on them; another plausible choice moves the
  heatmaps. One of them (b) was calibrated, on one number (34 deg at 25 kPa), so the
  Figure 6 optima are predictions of this model, not fits.
- **Failed designs shape an optimum.** A design whose path stops before a pressure (a limit
  point, or Newton failing) has no angle there; it is grey with a red x in the heatmaps, and
  an optimum next to such a design is flagged, since the best surviving design is then the
  one that *just* survives.
- **Reading of E/mu_r.** The paper reports optima at E/mu_r = 100 and 142 (E = 5 and 7.1
  MPa). Its prototype (70A, 7.02 MPa, n = 8) is its 30 kPa optimum, and its 45.4 deg at
  30 kPa and the experiment's 34 deg at 25 kPa are two different results: linear scaling of
  45.4 deg to 25 kPa gives 37.8 deg, 11 % above 34.
- **Linearity.** The paper reports an angle linear in pressure; this model's curve is convex
  (the bending rate grows with pressure as the tube balloons); see R^2 and the slopes above.
- **Mesh of the tube.** Like the paper (as the notes read it), the tube's triangles span
  whole cells, so the rubber cannot bulge between beams; the local ballooning the paper
  photographs for 70A (Figure 8) is outside the model. Using every beam node for the tube
  changes the angle by about 20 % (simulator/README.md).
- **Blocking force.** The model holds the tip's translation completely (its rotation free)
  and reports the lateral reaction; the paper says only that the tip was "connected to the
  force sensor". A load cell and fixture that let the tip move, the real rubber's softening
  at these strains, and leakage or viscoelastic relaxation in the test all lower a measured
  force; which of these explains the gap is not known.
- **Linear elastic cells.** The cells are linear elastic (the paper's assumption) although
  Table 1's moduli were fitted up to 5 % strain and the beam strains above are far larger;
  there the model is outside its data.
"""


def render_only(out_md: Path, fig_dir: Path) -> dict:
    """Rewrite the document from fig_dir/results.json and the sweep's CSV (no solving)."""
    results = json.loads((fig_dir / "results.json").read_text())
    sweep_dir = fig_dir / "fig6"
    results["fig6"] = json.loads((sweep_dir / "optimum.json").read_text())
    rows6 = read_rows(sweep_dir / "sweep.csv")
    results["fig6_trends"] = sweep_trends(rows6, FIG6_PRESSURES_KPA)
    results["fig6_constrained"] = constrained_optima(rows6, FIG6_PRESSURES_KPA)
    if "core" not in results:
        stamp = sweep_dir / "core_fingerprint.txt"
        finger = stamp.read_text().strip() if stamp.exists() else None
        results["core"] = {"git_at_start": None, "fingerprint": finger}
    out_md.write_text(render_markdown(results, out_md, fig_dir))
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
    args = ap.parse_args(argv)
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
