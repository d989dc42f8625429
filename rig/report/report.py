"""write_report: run folders in, one self-contained HTML page + figures + summary out."""

from __future__ import annotations

import csv
import datetime as dt
import json
import math
import os
import re
from pathlib import Path

from rig.errors import BadInput
from rig.prediction import is_paper_line
from rig.report import analysis as A
from rig.report import figures as F
from rig.report import html as H
from rig.report.load import Run, load_run
from rig.report.resumed import drop_joined
from rig.report.sim import SimRunner, load_design_file, load_sim_files

E = H.E

CSV_FIELDS = [
    "run_id", "status", "reason", "kind", "design", "n", "E_MPa", "hardness", "L_mm",
    "pressure_source", "n_steps", "n_cycles", "n_angles", "max_angle_deg",
    "max_angle_pressure_kPa", "angle_per_length_deg_per_mm", "slope_deg_per_kPa",
    "intercept_deg", "r2", "hysteresis_deg", "hysteresis_pct", "hysteresis_setpoint_kPa",
    "max_force_N", "max_force_pressure_kPa", "sim_source", "sim_converged", "n_compared",
    "mean_abs_dev_pct", "max_abs_dev_pct", "mean_dev_pct", "mean_abs_dev_deg",
    "max_abs_dev_deg", "within_band_fraction", "paper_prototype", "virtual", "specimen",
    "tip_free", "angle_25_deg", "sim_angle_25_deg", "angle_30_deg", "sim_angle_30_deg",
    "force_25_N", "sim_force_25_N", "sim_fixture", "missing", "path",
]  # fmt: skip


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "run"


def default_out(run_dirs: list[Path]) -> Path:
    if len(run_dirs) == 1:
        return run_dirs[0] / "report.html"
    try:
        common = Path(os.path.commonpath([str(p.resolve()) for p in run_dirs]))
    except ValueError:
        common = Path.cwd()
    return common / "report.html"


def _clean(v):
    """JSON-able: NaN -> None, numpy scalars -> Python."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, str):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _sim_pressures(run: Run) -> list[float]:
    sp = [float(x) for x in A.finite(run.steps["setpoint_kPa"])]
    meas = [float(x) for x in A.finite(A.measured_pressure(run))] if len(run.steps) else []
    if not sp and not meas:
        return []
    top = math.ceil(max(sp + meas) * 2) / 2  # the measured pressure may pass the setpoint
    return sorted({0.0, top, *sp})


FREE_TIP_N = A.FREE_TIP_N
PAPER_KPA = (25.0, 30.0)  # the paper's numbers are at these pressures: predict there too
FORCE_POINTS = 6  # a blocking-force solve per pressure: a few are enough for the figure


def _few(pressures: list[float], count: int) -> list[float]:
    if len(pressures) <= count:
        return pressures
    idx = sorted({round(i * (len(pressures) - 1) / (count - 1)) for i in range(count)})
    return [pressures[i] for i in idx]


def _designs_differ(a: dict, b: dict) -> list[str]:
    out = []
    for k in ("n", "E_MPa", "L_mm", "R_mm", "m"):
        va, vb = a.get(k), b.get(k)
        if va is None or vb is None:
            continue
        try:
            if abs(float(va) - float(vb)) > 1e-6 * max(1.0, abs(float(va))):
                out.append(f"{k} {vb} vs {va}")
        except (TypeError, ValueError):
            if va != vb:
                out.append(f"{k} {vb} vs {va}")
    return out


def _predictions(runs, sim, cache_dir, log):
    """One Prediction (or None) and one note (or None) per run."""
    preds, notes = [], []
    runner = None
    if sim is None or str(sim) == "none":
        return [None] * len(runs), ["not requested (--sim none)"] * len(runs), None
    design_file = str(sim).endswith(".toml") and str(sim) != "auto"
    if str(sim) != "auto" and not design_file:
        candidates = load_sim_files(sim)
        for run in runs:
            # the prediction for this run's design, if the file has it; else the first one
            match = [
                c for c in candidates if c.design and not _designs_differ(run.design, c.design)
            ]
            pred = match[0] if match else candidates[0]
            diff = _designs_differ(run.design, pred.design) if pred.design else []
            note = None
            if diff:
                note = "the simulation file is for another design (" + ", ".join(diff) + ")"
            preds.append(pred)
            notes.append(note)
        return preds, notes, None
    # auto: each run's own design; a Design TOML (e.g. `softbend fit --out`): that design
    fitted = load_design_file(sim) if design_file else None
    runner = SimRunner(cache_dir=cache_dir, log=log)
    for run in runs:
        design = fitted if fitted is not None else run.design
        pressures = _sim_pressures(run)
        if not pressures:
            preds.append(None)
            notes.append("no pressures to simulate (the run has no steps)")
            continue
        try:
            if run.manifest.get("kind") == "block":  # the tip is held: predict the force
                pressures = sorted({*_few(pressures, FORCE_POINTS), PAPER_KPA[0]})
                pred = runner.predict_force(design, pressures)
            else:
                pred = runner.predict(design, sorted({*pressures, *PAPER_KPA}))
        except Exception as exc:  # a failed solve must not lose the measured data
            preds.append(None)
            notes.append(f"simulator failed: {type(exc).__name__}: {exc}")
            continue
        note = f"prediction for the design in {Path(sim).name}" if design_file else None
        if not design:
            note = "the run records no design: the simulator ran the default (paper) design"
        if not pred.converged:
            last = max(pred.pressures_kPa) if pred.pressures_kPa else 0.0
            note = f"the simulator stopped at {last:g} kPa ({pred.reason or 'not converged'})"
        preds.append(pred)
        notes.append(note)
    return preds, notes, runner


def _banner(run: Run) -> str:
    if not run.aborted and run.status == "complete":
        return ""
    problems = [e for e in run.events if e.is_problem][-8:]
    items = "".join(f"<li>{E(e.time)} <b>{E(e.level)}</b> {E(e.message)}</li>" for e in problems)
    if run.aborted:
        head = f"Run {E(run.run_id)} was ABORTED"
    else:
        head = f"Run {E(run.run_id)} did not finish (status: {E(run.status)})"
    reason = run.manifest.get("reason")
    reason_html = f": {E(str(reason))}" if reason else ""
    last = ""
    if len(run.steps):
        last = (
            f" It stopped after {len(run.steps)} step(s); the data up to there are reported below."
        )
    return (
        f'<div class="banner" data-run="{E(run.run_id)}"><strong>{head}</strong>{reason_html}.'
        f"{last}" + (f"<ul>{items}</ul>" if items else "") + "</div>"
    )


def _virtual_prediction_source(run: Run):
    """What the virtual rig that made this run showed (manifest rig.prediction.source)."""
    rig = run.manifest.get("rig")
    pred = rig.get("prediction") if isinstance(rig, dict) else None
    return pred.get("source") if isinstance(pred, dict) else None


def paper_line_banner(runs) -> str:
    """A banner when a virtual rig showed the paper's line (asked for) instead of a simulation."""
    hits = [(r, _virtual_prediction_source(r)) for r in runs]
    hits = [(r, src) for r, src in hits if is_paper_line(src)]
    if not hits:
        return ""
    names = ", ".join(E(r.run_id) for r, _ in hits)
    sources = "; ".join(sorted({E(str(src)) for _, src in hits}))
    return (
        f'<div class="banner paper-line"><strong>Prediction: the paper\'s line, not a '
        f"simulation</strong>. The virtual rig of {names} showed the paper's published line "
        "(34 deg and 1.3 N at 25 kPa, its n = 8, Shore 70A prototype) instead of the "
        f"simulator's prediction ({sources}): its frames and forces follow that line, so "
        "agreement with it says nothing about the simulator.</div>"
    )


def _ok(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def findings(row: dict) -> list[str]:
    """The run in a few sentences, for the reader deciding the next design."""
    out = []
    if _ok(row.get("max_angle_deg")):
        text = (
            f"Max bending {row['max_angle_deg']:.1f} deg at {row['max_angle_pressure_kPa']:.1f} "
            f"kPa ({row['angle_per_length_deg_per_mm']:.3f} deg/mm)"
        )
        if row.get("paper_prototype"):
            text += "; the paper's prototype: 34 deg at 25 kPa (0.43 deg/mm)"
        out.append(text + ".")
    if _ok(row.get("slope_deg_per_kPa")) and _ok(row.get("r2")):
        out.append(
            f"Linear in pressure: {row['slope_deg_per_kPa']:.3f} deg/kPa, R^2 = {row['r2']:.4f}."
        )
    if _ok(row.get("hysteresis_deg")):
        out.append(
            f"Hysteresis {row['hysteresis_deg']:.2f} deg ({row['hysteresis_pct']:.1f} % of the "
            f"max angle) at {row['hysteresis_setpoint_kPa']:g} kPa."
        )
    if _ok(row.get("max_abs_dev_pct")):
        within = row["within_band_fraction"] * 100
        verdict = "within" if row["max_abs_dev_pct"] <= A.BAND_PCT else "not within"
        out.append(
            f"Against the simulator: mean |deviation| {row['mean_abs_dev_pct']:.1f} %, max "
            f"{row['max_abs_dev_pct']:.1f} % ({within:.0f} % of {row['n_compared']} steps within "
            f"+/-{A.BAND_PCT:g} %): {verdict} the paper's 10 % agreement."
        )
    if _ok(row.get("max_force_N")) and row.get("kind") == "block":
        out.append(
            f"Blocking force up to {row['max_force_N']:.2f} N at "
            f"{row['max_force_pressure_kPa']:.1f} kPa (paper, 70A: 1.3 N at 25 kPa)."
        )
    return out


def _run_section(run, row, figs, dev, missing, notes) -> str:
    from rig.report.paper import comparison

    m = run.manifest
    parts = [
        f'<section class="run" id="run-{E(_slug(run.run_id))}" data-run="{E(run.run_id)}">',
        H.virtual_banner(row["specimen"], run.run_id) if row.get("virtual") else "",
        f'<h2>Run {E(run.run_id)} <span class="badge {E(run.status)}">{E(run.status)}</span></h2>',
        f'<p class="meta">{E(str(m.get("kind") or "run"))}; {E(row["design"])}; started '
        f"{E(str(m.get('started_utc') or '?'))}, ended {E(str(m.get('ended_utc') or '—'))}; "
        f"folder {E(str(run.path))}</p>",
        _banner(run),
    ]
    if missing:
        parts.append(
            '<div class="missing"><b>Not in this run:</b><ul>'
            + "".join(f"<li>{E(x)}</li>" for x in missing)
            + "</ul>It is reported with what it has.</div>"
        )
    if notes:
        parts.append('<p class="note">While reading: ' + "; ".join(E(n) for n in notes) + "</p>")
    found = findings(row)
    if found:
        parts.append('<ul class="findings">' + "".join(f"<li>{E(x)}</li>" for x in found) + "</ul>")
    for key in ("angle", "deviation", "tracking", "force", "frames"):
        if key in figs:
            parts.append(H.figure_html(figs[key], f"{_slug(run.run_id)}-{key}"))
    parts.append("<h3>The paper's numbers beside this run's</h3>")
    parts.append(H.paper_table(comparison(row)))
    parts.append("<h3>Steps compared with the simulator</h3>")
    parts.append(H.steps_table(dev))
    parts.append("<h3>Metadata</h3><div class='grid2'><div><h4>Design</h4>")
    parts.append(H.kv_table(run.design))
    parts.append("<h4>Design from</h4>" + H.kv_table(m.get("design_source") or {}))
    parts.append("<h4>Run metadata</h4>" + H.kv_table(m.get("meta") or {}))
    if row.get("virtual") and isinstance(m.get("specimen"), dict):
        # the twin's truth, shown as such; nothing in the report is compared with it
        parts.append("<h4>Virtual specimen (the twin's truth)</h4>")
        parts.append(H.kv_table({k: v for k, v in m["specimen"].items() if k != "tolerances"}))
    parts.append("<h4>Software</h4>" + H.kv_table(m.get("software") or {}))
    parts.append("<h4>Plan</h4>" + H.kv_table(m.get("plan") or {}))
    parts.append("<h4>Safety limits (what holds the chamber)</h4>" + H.kv_table(limit_bands(m)))
    parts.append("</div><div><h4>Devices (rig)</h4>" + H.kv_table(m.get("rig") or {}))
    parts.append("<h4>Firmware</h4>" + H.kv_table(m.get("firmware") or {}))
    parts.append("<h4>Calibration</h4>" + H.kv_table(m.get("calibration") or {}))
    parts.append("</div></div>")
    n_prob = sum(e.is_problem for e in run.events)
    parts.append(f"<h3>Events and faults ({len(run.events)} events, {n_prob} warnings/errors)</h3>")
    parts.append(H.events_table(run.events))
    parts.append("</section>")
    return "".join(parts)


def limit_bands(manifest: dict) -> dict:
    """The run's pressure limits as they really hold, not as nominal numbers: the host's on
    the calibrator, the firmware's cap and trip only as good as the ITV2050 (+/-1 % F.S. =
    +/-9 kPa), the relief valve as the last backstop (COMMISSIONING.md, section 3)."""
    from rig.link import hardware as hw

    plan = manifest.get("plan") or {}
    limit = plan.get("limit_kPa", 30.0)
    acc = 0.01 * hw.VALVE_FULL_KPA
    cap = hw.MAX_C_CAP * hw.KPA_PER_COUNT
    trip = (hw.TRIP_ADC_CAP * hw.ADC_REF_MV / hw.ADC_COUNTS - hw.MON_ZERO_MV) * hw.VALVE_FULL_KPA
    trip /= hw.MON_FULL_MV - hw.MON_ZERO_MV
    virtual = bool(manifest.get("virtual"))
    return {
        "host limit": f"{limit:g} kPa on the calibrator (aborts and vents above it)",
        "firmware cap": f"{cap:.1f} kPa nominal command; on an ITV2050 (+/-{acc:.0f} kPa) "
        f"{cap - acc:.0f}-{cap + acc:.0f} kPa in the chamber",
        # it fires at 237 ADC counts: a monitor reading between 35.4 and the 36 kPa it is set to
        "firmware trip": f"{trip:.1f}-{hw.LIMIT_TRIP_KPA:g} kPa on the valve's monitor; "
        f"{int(trip - acc)}-{round(hw.LIMIT_TRIP_KPA + acc)} kPa in the chamber",
        "last backstop": "the relief valve, set and checked against the calibrator "
        "(COMMISSIONING.md); `softbend doctor --valve-range` measures this valve's offset"
        + ("; virtual rig: a twin, no real valve" if virtual else ""),
    }


DEFINITIONS = [
    ("measured pressure", "the calibrator's reading at the step (the valve monitor where a "
     "step lacks it); the valve monitor if the run has no calibrator; the setpoint only if "
     "the run logged no pressure at all; a step without a reading is left out"),
    ("max bending angle", "largest angle of the steps whose angle is valid (angle_ok)"),
    ("angle per length", "max angle / tube length L of the design"),
    ("slope, R^2", "least-squares line through all valid steps, both branches, every cycle"),
    ("hysteresis", "largest |mean down - mean up| over the setpoints reached on both branches "
     "(means over cycles)"),
    ("max blocking force", "largest force of the steps (of the samples if no step has one)"),
    ("deviation", "measured - predicted angle, the prediction interpolated at the step's "
     "measured pressure; in % of the prediction where it is at least "
     f"{A.MIN_SIM_DEG:g} deg; steps beyond the predicted range are not compared"),
    ("paper", "Pan et al., Sci China Tech Sci 63 (2020) 2518: 34 deg (0.43 deg/mm) at 25 kPa, "
     "1.3 N, simulation within 10 %, for n = 8 and Shore 70A; 80A and 90A only as photos; its "
     "simulation: 45.4 deg at 30 kPa"),
    ("angle at 25 / 30 kPa", "the up branch's angles interpolated at 25 (30) kPa, if the run "
     "reached it within 0.5 kPa; simulated: the prediction for the run's own design there"),
    ("flag", "a number of ours more than 10 % from the paper's; the reason is quoted from "
     "simulator/README.md or simulator/REPRODUCTION.md"),
    ("tip free", "a ramp whose tip force stays below 0.05 N (or has no force sensor): no "
     "blocking force is reported for it"),
    ("virtual rig", "synthetic data: a specimen of its own (the design within manufacturing "
     "tolerances, solved by the simulator, with Mullins softening, creep and hysteresis; "
     "rig/specimen.py) measured by the real vision on rendered frames"),
]  # fmt: skip


def write_report(
    run_dirs, out=None, sim="auto", *, cache_dir=None, log=None, study=None, band=None
) -> Path:
    """Write the sim-versus-experiment report of one or more run folders.

    sim: "auto" (run the simulator for each run's design, cached on disk), "none", or the
    path of a `softbend simulate --json` document. Returns the HTML path; beside it
    `<stem>_figures/` (PNG + SVG of every figure), `<stem>_summary.csv` and `.json`.
    study: the study section (rig/report/study_page.py: runs grouped by design and
    specimen, `groups` in the JSON, `<stem>_study.csv`); None = when the runs name their
    specimens and repeat something (rig.report.study.wants_study). band: its prediction
    band, "auto" (simulator.band, cached), "none" or a `softbend simulate --band --json`
    file; None follows sim (auto with sim="auto", else none).
    """
    log = log or (lambda msg: None)
    if isinstance(run_dirs, str | os.PathLike):
        run_dirs = [run_dirs]
    run_dirs = [Path(p) for p in run_dirs]
    if not run_dirs:
        raise BadInput("no run folder given")
    runs = drop_joined([load_run(p) for p in run_dirs])  # a resumed run joins its first
    ids = [r.run_id for r in runs]
    if len(set(ids)) != len(ids):  # same run id twice: tell them apart by folder
        for r in runs:
            r.manifest = {**r.manifest, "run_id": f"{r.run_id}@{r.path.name}"}
    out = Path(out) if out else default_out(run_dirs)
    if out.suffix.lower() not in (".html", ".htm"):
        out = out / "report.html" if out.is_dir() else out.with_suffix(".html")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig_dir = out.parent / f"{out.stem}_figures"
    fig_dir.mkdir(exist_ok=True)

    preds, sim_notes, runner = _predictions(runs, sim, cache_dir, log)

    import matplotlib

    with matplotlib.rc_context(F.RC):
        rows, sections, all_figs, overlay_fig = _draw_runs(runs, preds, sim_notes, log)
        st = None
        from rig.report.study import wants_study

        if study or (study is None and wants_study(runs)):
            from rig.report.study_page import build_study

            if band is None:
                band = "auto" if str(sim) == "auto" else "none"
            st = build_study(runs, band=band, cache_dir=cache_dir, log=log)
            all_figs.extend(st.figures)
    _write_outputs(out, fig_dir, runs, rows, sections, all_figs, overlay_fig, sim, runner, st)
    return out


def _draw_runs(runs, preds, sim_notes, log):
    rows, sections, overlay_in, all_figs = [], [], [], []
    for run, pred, sim_note in zip(runs, preds, sim_notes):
        log(f"report: {run.run_id}")
        slug = _slug(run.run_id)
        row = A.summarize(run, pred)
        missing = A.missing_parts(run)
        if pred is None:
            missing.append(f"no simulator prediction: {sim_note}")
        elif sim_note:
            missing.append(f"simulator: {sim_note}")
        row["missing"] = missing
        valid = A.valid_angle_steps(run)
        stats = A.cycle_stats(valid)
        dev = A.deviations(valid, pred)
        force = A.force_steps(run)
        figs = {}
        if len(valid) or run.manifest.get("kind") != "block":
            figs["angle"] = F.angle_vs_pressure(run, valid, stats, pred, row, f"{slug}_angle")
        if pred is not None and dev["dev_deg"].notna().any():
            figs["deviation"] = F.deviation(dev, f"{slug}_deviation", F.virtual_mark(run))
        if len(run.samples):
            figs["tracking"] = F.pressure_tracking(run, f"{slug}_pressure")
        free_tip = row["tip_free"] and len(force)
        if free_tip:
            missing.append(
                f"tip force below {FREE_TIP_N:g} N throughout: the tip was free, so no blocking "
                "force (that comes from a block run)"
            )
        elif len(force):
            figs["force"] = F.force_vs_pressure(run, force, pred, row, f"{slug}_force")
        files = dict(A.frame_files(run))
        if files:
            pick = F.pick_frames(run, list(files.items()))
            strip = F.frame_strip(run, pick, files, A.measured_pressure(run), f"{slug}_frames")
            if strip is not None:
                figs["frames"] = strip
        all_figs.extend(figs.values())
        rows.append(row)
        overlay_in.append((run, row, valid, pred, force))
        sections.append(_run_section(run, row, figs, dev, missing, run.notes))

    overlay_fig = None
    if len(runs) > 1:
        overlay_fig = F.overlay(overlay_in, "overlay")
        all_figs.insert(0, overlay_fig)
    return rows, sections, all_figs, overlay_fig


def _write_outputs(out, fig_dir, runs, rows, sections, all_figs, overlay_fig, sim, runner, st=None):
    figure_files = []
    for fig in all_figs:
        (fig_dir / f"{fig.name}.png").write_bytes(fig.png)
        (fig_dir / f"{fig.name}.svg").write_text(fig.svg, encoding="utf-8")
        figure_files += [str(fig_dir / f"{fig.name}.png"), str(fig_dir / f"{fig.name}.svg")]
    for old in [*fig_dir.glob("*.png"), *fig_dir.glob("*.svg")]:
        if str(old) not in figure_files:  # left by an earlier report of other runs
            old.unlink()

    from rig import __version__

    now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    title = "softbend report: " + ", ".join(r.run_id for r in runs)
    sim_desc = "none" if str(sim) == "none" else ("auto" if str(sim) == "auto" else str(sim))
    nav = "".join(
        f'<li><a href="#run-{E(_slug(r.run_id))}">{E(r.run_id)}</a> ({E(r.status)})</li>'
        for r in runs
    )
    virtual = [r for r in rows if r.get("virtual")]
    heading = "simulation vs experiment"
    if virtual:
        heading = "simulation vs VIRTUAL RIG (synthetic data)"
        if len(virtual) < len(rows):
            heading = "simulation vs experiment and VIRTUAL RIG runs"
    labels = sorted({r["specimen"] for r in virtual})
    top = H.virtual_banner("; ".join(labels)) if virtual else ""
    header = (
        top + f"<header><h1>Bending actuator: {E(heading)}</h1>"
        f'<p class="meta">{len(runs)} run(s); generated {now} by softbend {E(__version__)}; '
        f"simulator: {E(sim_desc)}"
        + (
            f" (cache {E(str(runner.root))}: {runner.hits} hit(s), {runner.misses} solve(s))"
            if runner
            else ""
        )
        + f"; figures as PNG/SVG in {E(fig_dir.name)}/</p>"
        + "<nav><b>Contents</b><ol><li><a href='#summary'>Summary</a></li>"
        + ("<li><a href='#study'>Study</a></li>" if st is not None else "")
        + nav
        + "<li><a href='#definitions'>Definitions</a></li></ol></nav></header>"
    )
    body = [paper_line_banner(runs) + "".join(_banner(r) for r in runs if r.aborted)]
    body.append(
        '<section id="summary"><h2>Summary</h2>' + H.summary_table(rows) + '<p class="note">'
        "Numbers from each run's steps.csv (definitions at the end). The paper's column is "
        "its n = 8, Shore 70A prototype; a run of another design is not expected to match "
        "it. Red: more than the paper's 10 % off (each run's paper table gives the reason); "
        "blocking-force rows only for runs whose tip was held.</p></section>"
    )
    if overlay_fig is not None:
        body.append(H.figure_html(overlay_fig, "overlay"))
    if st is not None:  # the study (rig/report/study_page.py), before the runs' sections
        body.extend(st.sections)
    body.extend(sections)
    body.append(
        '<section id="definitions"><h2>Definitions</h2><table class="kv">'
        + "".join(f"<tr><th>{E(k)}</th><td>{E(v)}</td></tr>" for k, v in DEFINITIONS)
        + "</table></section>"
    )
    out.write_text(H.page(title, header, body), encoding="utf-8")

    clean_rows = [_clean(r) for r in rows]
    csv_path = out.parent / f"{out.stem}_summary.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_FIELDS, extrasaction="ignore")
        w.writeheader()
        for r in clean_rows:
            w.writerow({k: ("; ".join(v) if isinstance(v, list) else v) for k, v in r.items()})
    doc = {
        "report": str(out),
        "generated_utc": now,
        "software": {"version": __version__},
        "sim": {
            "mode": sim_desc,
            "cache_dir": str(runner.root) if runner else None,
            "cache_hits": runner.hits if runner else 0,
            "solves": runner.misses if runner else 0,
        },
        "paper": A.PAPER,
        "runs": clean_rows,
        "figures": figure_files,
        "summary_csv": str(csv_path),
    }
    if st is not None:
        from rig.report.study_page import write_study_csv

        study_csv = out.parent / f"{out.stem}_study.csv"
        write_study_csv(study_csv, st.rows)
        doc.update(groups=st.groups, comparisons=st.comparisons, study_csv=str(study_csv))
    json_path = out.parent / f"{out.stem}_summary.json"
    json_path.write_text(json.dumps(_clean(doc), indent=2), encoding="utf-8")


def summary_path(html_path: Path) -> Path:
    html_path = Path(html_path)
    return html_path.parent / f"{html_path.stem}_summary.json"
