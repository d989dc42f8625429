"""The study report's page: per design the branches with their spread and the prediction
band, the tables, the paper's comparisons; the same numbers in `<stem>_study.csv` and
in the summary JSON's `groups` (rig/report/study.py computes them).

    study = build_study(runs, band="auto" | "none" | FILE, cache_dir=None, log=print)
    study.groups (the JSON list), study.sections (HTML), study.figures, study.rows (CSV)
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from html import escape as E
from pathlib import Path

import numpy as np

from rig.report import html as H
from rig.report.figures import DOWN, SIM, UP, _legend, _new, _render
from rig.report.study import REFERENCE_KPA, Group, comparisons, design_key, study_groups

CSV_COLUMNS = [
    "design_key", "design", "quantity", "pressure_kPa", "mean", "sd", "n",
    "band_nominal", "band_p05", "band_p50", "band_p95",
]  # fmt: skip
VIRTUAL_NOTE = (
    "virtual rig: synthetic data. Each registered specimen is drawn within the same "
    "tolerances the band propagates (simulator/tolerances.py), plus the rubber layer "
    "(Mullins, creep, play) the band's elastic model does not have."
)

STUDY_DEFINITIONS = [
    ("groups", "runs grouped by the manifest's design (its Design fields) and by specimen "
     "(meta.specimen_id; a run without one is a specimen of its own)"),
    ("cycles", "a ramp run's steps of one cycle number; loading = up steps, unloading = down "
     "steps with the peak; a cycle starting above the run's start takes the previous cycle's "
     "last step as its start"),
    ("first cycle", "cycle 0 of a run whose specimen was not preconditioned before it (a "
     "precondition run of the specimen earlier, or precondition steps in the run): shown "
     "apart; every other cycle is conditioned"),
    ("mean +/- s.d.", "per specimen the mean over its conditioned cycles, then the mean and "
     "the sample s.d. (n - 1) across specimens; n = specimens; no s.d. of one"),
    ("hysteresis", "per conditioned cycle the mean gap (unloading - loading) over the shared "
     "setpoints strictly between start and peak, and the loop's area (trapezoid, deg kPa); "
     "mean, sample s.d. and n over cycles"),
    ("first-cycle softening", "per specimen the conditioned mean loading angle at the top "
     "setpoint minus the first cycle's; mean and s.d. across specimens"),
    ("repeatability", "one-way random-effects ANOVA of the conditioned loading angle at 25 "
     "kPa (else the top shared setpoint): within-specimen s.d. = sqrt(MSW), between-specimen "
     "s.d. = sqrt(max(0, (MSB - MSW) / n0)); with the specimens k and cycles N"),
    ("prediction band", "the 5-95 % of the FE model over the manufacturing tolerances "
     "(simulator/band.py: T, b, t, hardness; quadratic surrogate on 9 solves, checked "
     "against a 256-sample Monte Carlo); the design's mean inside it at every setpoint or "
     "not, and by how much (deg and % of the band's width); the likely reason is a "
     "heuristic"),
]  # fmt: skip


@dataclass
class Study:
    groups: list[dict]
    comparisons: dict
    sections: list[str] = field(default_factory=list)
    figures: list = field(default_factory=list)
    rows: list[dict] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- bands


def load_band_file(path) -> dict[str, dict]:
    """design_key -> band document from a `softbend simulate --band --json` file (one
    document or a list)."""
    doc = json.loads(Path(path).read_text(encoding="utf-8"))
    docs = doc if isinstance(doc, list) else [doc]
    out = {}
    for d in docs:
        if isinstance(d, dict) and isinstance(d.get("design"), dict) and d.get("band"):
            out[design_key(d["design"])] = d
    return out


def compute_bands(groups: list[Group], band, cache_dir=None, log=None) -> dict:
    """design_key -> band document (or a string: why there is none)."""
    log = log or (lambda m: None)
    if band in (None, "none"):
        return {g.key: "no prediction band (--band none)" for g in groups}
    if band != "auto":
        got = load_band_file(band)
        return {g.key: got.get(g.key, f"no band for this design in {band}") for g in groups}
    out: dict = {}
    try:
        from simulator import Design
        from simulator.band import BandError, prediction_band
    except ImportError as exc:
        return {g.key: f"no band: the simulator does not import ({exc})" for g in groups}
    for g in groups:
        ps = sorted({p for c in g.cycles for p in c.up} | {p for d in g.force.values() for p in d})
        ps = [p for p in ps if 0 < p <= 30.0]
        if not ps:
            out[g.key] = "no band: no setpoint above 0 kPa"
            continue
        log(f"report: prediction band for {g.label} ({len(ps)} pressures)")
        try:
            res = prediction_band(
                Design.from_dict(g.design),
                ps,
                blocking="pinned" if g.force else None,
                cache_dir=None if cache_dir is None else Path(cache_dir) / "band",
                progress=log,
            )
            out[g.key] = res.to_dict()
        except (BandError, ValueError) as exc:
            out[g.key] = f"no band: {exc}"
    return out


# --------------------------------------------------------------------------- figures


def _band_fill(ax, rows, label, color=SIM):
    if not rows:
        return
    if rows[0]["pressure_kPa"] > 0:  # the model is exactly 0 at 0 kPa: the band starts there
        rows = [{"pressure_kPa": 0.0, "nominal": 0.0, "p05": 0.0, "p95": 0.0}, *rows]
    p = [r["pressure_kPa"] for r in rows]
    ax.fill_between(
        p, [r["p05"] for r in rows], [r["p95"] for r in rows], color=color, alpha=0.14,
        lw=0, label=f"{label}: 5-95 % band",
    )  # fmt: skip
    ax.plot(p, [r["nominal"] for r in rows], "--", color=color, lw=1.1, label=f"{label}: nominal")


def _errorbars(ax, rows, color, marker, label):
    rows = [r for r in rows if r["mean"] is not None]
    if not rows:
        return
    if rows[0]["pressure_kPa"] > 0:  # the model is exactly 0 at 0 kPa: the band starts there
        rows = [{"pressure_kPa": 0.0, "nominal": 0.0, "p05": 0.0, "p95": 0.0}, *rows]
    p = [r["pressure_kPa"] for r in rows]
    m = [r["mean"] for r in rows]
    sd = [r["sd"] if r["sd"] is not None else 0.0 for r in rows]
    ax.errorbar(p, m, yerr=sd, fmt=marker + "-", color=color, ms=4, lw=1.5, capsize=3, label=label)


def angle_figure(g: Group, name: str):
    fig, ax = _new()
    doc = g.to_dict()
    _band_fill(ax, doc["band"], "model")
    for s in g.specimens:
        for branch, color in (("up", UP), ("down", DOWN)):
            d = g.specimen_branch(s, branch)
            if d:
                ax.plot(list(d), list(d.values()), "-", color=color, lw=0.6, alpha=0.35)
    _errorbars(ax, doc["angle"], UP, "^", "loading: mean +/- s.d. across specimens")
    _errorbars(ax, doc["angle_unloading"], DOWN, "v", "unloading: mean +/- s.d.")
    first = [r for r in doc["angle_first_cycle"] if r["mean"] is not None]
    if first:
        ax.plot(
            [r["pressure_kPa"] for r in first], [r["mean"] for r in first], ":", color="#2ca02c",
            lw=1.6, label="first cycle (loading), apart",
        )  # fmt: skip
    ax.set_xlabel("pressure (setpoint), kPa")
    ax.set_ylabel("bending angle, deg")
    ax.set_title(f"{g.label}: {len(g.specimens)} specimen(s), {doc['cycles']} conditioned cycles")
    _legend(ax, loc="upper left")
    cap = (
        "Thin lines: each specimen's conditioned mean (loading blue, unloading red). Error "
        "bars: sample s.d. across specimens. Shaded: the model's 5-95 % band over the "
        "manufacturing tolerances, dashed its nominal."
    )
    return _render(fig, name, f"Angle against pressure, {g.label}", cap, _mark(g))


def force_figure(g: Group, name: str):
    fig, ax = _new(h=3.6)
    doc = g.to_dict()
    _band_fill(ax, doc["force_band"], "model (pinned tip)")
    for d in g.force.values():
        ax.plot(list(d), list(d.values()), "-", color=UP, lw=0.6, alpha=0.35)
    _errorbars(ax, doc["force"], UP, "o", "mean +/- s.d. across specimens")
    ax.set_xlabel("pressure (setpoint), kPa")
    ax.set_ylabel("blocking force, N")
    ax.set_title(f"{g.label}: blocking force")
    _legend(ax, loc="upper left")
    cap = "Thin lines: each specimen's block runs; shaded: the model's 5-95 % band."
    return _render(fig, name, f"Blocking force against pressure, {g.label}", cap, _mark(g))


def comparison_figure(comp: dict, name: str, virtual: bool):
    fams = [(k, comp[k]) for k in ("hardness", "n") if comp.get(k)]
    if not fams:
        return None
    fig, axes = _new(w=7.5, h=3.4, cols=len(fams))
    axes = np.atleast_1d(axes)
    for ax, (kind, pts) in zip(axes, fams):
        xs = [(p["E_MPa"] if kind == "hardness" else p["n"]) for p in pts]
        labels = [(p["hardness"] or f"{p['E_MPa']:g} MPa") if kind == "hardness" else str(p["n"])
                  for p in pts]  # fmt: skip
        pos = np.arange(len(pts), dtype=float)
        for i, p in enumerate(pts):
            b = p.get("band")
            if b:
                ax.vlines(pos[i] + 0.12, b["p05"], b["p95"], color=SIM, lw=5, alpha=0.3,
                          label="model 5-95 %" if i == 0 else None)  # fmt: skip
                ax.plot(pos[i] + 0.12, b["nominal"], "_", color=SIM, ms=12,
                        label="model nominal" if i == 0 else None)  # fmt: skip
            m = p.get("measured")
            if m and m.get("mean") is not None:
                lab = "measured mean +/- s.d." if i == 0 else None
                ax.errorbar(pos[i] - 0.12, m["mean"], yerr=m["sd"] or 0.0, fmt="o", color=UP,
                            capsize=3, label=lab)  # fmt: skip
        ax.set_xticks(pos, labels)
        ax.set_xlabel("Shore hardness" if kind == "hardness" else "cells along, n")
        ax.set_ylabel(f"angle at {comp['pressure_kPa']:g} kPa, deg")
        del xs
    _legend(axes[0], loc="best")
    mark = VIRTUAL_NOTE.split(".")[0] if virtual else None
    cap = (
        f"The paper's comparisons (Figures 8-9) at {comp['pressure_kPa']:g} kPa: measured "
        "(conditioned loading, mean and sample s.d. across specimens) beside the model's band."
    )
    return _render(fig, name, "Angle against hardness and against n", cap, mark)


def _mark(g: Group):
    return VIRTUAL_NOTE.split(".")[0] if g.virtual else None


# --------------------------------------------------------------------------- html, csv


def _ms(d: dict | None, unit: str, digits: int = 2) -> str:
    if not d or d.get("mean") is None:
        return f"— ({E((d or {}).get('why', 'no data'))})"
    sd = d.get("sd")
    sd_txt = f" +/- {sd:.{digits}f}" if sd is not None else " (no s.d. of one)"
    return f"{d['mean']:.{digits}f}{sd_txt} {unit} (n = {d['n']})"


def _verdict(check: dict | None, unit: str, note: str | None) -> str:
    if check is None:
        return f"— ({E(note or 'no band')})"
    if check["inside"] is None:
        return "— (no setpoint within the band's pressures)"
    if check["inside"]:
        return f"inside at all {check['checked']} setpoints"
    w = check["worst"]
    by = w.get(f"by_{unit}")
    pct = w.get("by_pct_of_width")
    return (
        f'<span class="flag">OUTSIDE</span> at {len(check["outside"])} of {check["checked"]} '
        f"setpoints; worst {w['side']} by {by:+.2f} {unit} ({pct:+.0f} % of the band's width) "
        f"at {w['pressure_kPa']:g} kPa; likely reason: {E(check['reason'])}"
    )


def group_section(doc: dict, figs: list, gid: str) -> str:
    rep = doc["repeatability"]
    soft = doc["first_cycle_softening"]
    rep_txt = "— (" + E(rep.get("why", "")) + ")"
    if rep.get("within_sd_deg") is not None or rep.get("between_sd_deg") is not None:
        w, b = rep.get("within_sd_deg"), rep.get("between_sd_deg")
        rep_txt = (
            f"within-specimen s.d. {'—' if w is None else f'{w:.3f}'} deg, between-specimen "
            f"s.d. {'—' if b is None else f'{b:.3f}'} deg at {rep['pressure_kPa']:g} kPa "
            f"(k = {rep['specimens']} specimens, N = {rep['cycles']} cycles)"
            + (f"; {E(rep['why'])}" if rep.get("why") else "")
        )
    rows = [
        ("specimens", ", ".join(E(s) for s in doc["specimens"])),
        ("runs / conditioned cycles / first cycles",
         f"{len(doc['runs'])} / {doc['cycles']} / {doc['first_cycles']}"),
        ("hysteresis, mean gap", _ms(doc["hysteresis_deg"], "deg")),
        ("hysteresis, loop area", _ms(doc["hysteresis_area_deg_kPa"], "deg kPa", 1)),
        ("first-cycle softening", _ms(soft["deg"], "deg") + "; " + _ms(soft["pct"], "%", 1)),
        ("repeatability", rep_txt),
        ("angle inside the band", _verdict(doc["band_check"], "deg", doc["band_note"])),
    ]  # fmt: skip
    if doc["force"]:
        rows.append(("force inside the band", _verdict(doc["force_band_check"], "N", None)))
    table = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in rows)
    per = "".join(
        f"<tr><td>{E(c['specimen'])}</td><td>{E(c['run_id'])}</td><td>{c['cycle']}</td>"
        f"<td>{'first' if c['first'] else 'conditioned'}</td>"
        f"<td>{_num(c['mean_gap_deg'], 3)}</td><td>{_num(c['loop_area_deg_kPa'], 2)}</td></tr>"
        for c in doc["hysteresis_per_cycle"]
    )
    virtual = f'<p class="note">{E(VIRTUAL_NOTE)}</p>' if doc["virtual"] else ""
    return (
        f'<section class="study-group" id="{E(gid)}" data-design="{E(doc["design_key"])}" '
        f'data-inside-band="{json.dumps(doc["inside_band"])}">'
        f"<h3>{E(doc['design_label'])}</h3>{virtual}"
        f'<table class="kv">{table}</table>'
        + "".join(H.figure_html(f, f"{gid}-{i}") for i, f in enumerate(figs))
        + "<details><summary>hysteresis per cycle</summary><table><tr><th>specimen</th>"
        "<th>run</th><th>cycle</th><th></th><th>mean gap, deg</th><th>area, deg kPa</th></tr>"
        + per
        + "</table></details></section>"
    )


def _num(v, digits):
    return "—" if v is None else f"{v:.{digits}f}"


def csv_rows(groups: list[dict]) -> list[dict]:
    out = []
    for g in groups:
        bands = {"angle": g["band"] or [], "force": g["force_band"] or []}
        for quantity, key, bkey in (
            ("angle_loading_deg", "angle", "angle"),
            ("angle_unloading_deg", "angle_unloading", None),
            ("angle_first_cycle_deg", "angle_first_cycle", None),
            ("force_N", "force", "force"),
        ):
            for r in g[key]:
                b = _band_at(bands.get(bkey) or [], r["pressure_kPa"]) if bkey else {}
                out.append(
                    {
                        "design_key": g["design_key"],
                        "design": g["design_label"],
                        "quantity": quantity,
                        "pressure_kPa": r["pressure_kPa"],
                        "mean": r["mean"],
                        "sd": r["sd"],
                        "n": r["n"],
                        "band_nominal": b.get("nominal"),
                        "band_p05": b.get("p05"),
                        "band_p50": b.get("p50"),
                        "band_p95": b.get("p95"),
                    }
                )
    return out


def _band_at(rows: list[dict], p: float) -> dict:
    return next((x for x in rows if abs(x["pressure_kPa"] - p) < 1e-6), {})


def write_study_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})


# --------------------------------------------------------------------------- the study


def build_study(runs, band="auto", cache_dir=None, log=None, draw: bool = True) -> Study:
    """The study of the runs: groups (with bands), their JSON, figures, HTML and CSV rows."""
    log = log or (lambda m: None)
    groups = study_groups(runs)
    bands = compute_bands(groups, band, cache_dir, log)
    for g in groups:
        b = bands.get(g.key)
        g.band = b if isinstance(b, dict) else None
        g.band_note = b if isinstance(b, str) else None
    docs = [g.to_dict() for g in groups]
    comp = comparisons(groups, REFERENCE_KPA)
    study = Study(docs, comp, rows=csv_rows(docs))
    if not draw:
        return study
    sections = []
    for i, (g, doc) in enumerate(zip(groups, docs)):
        figs = []
        if doc["angle"] or doc["angle_first_cycle"]:
            figs.append(angle_figure(g, f"study{i}_angle"))
        if doc["force"]:
            figs.append(force_figure(g, f"study{i}_force"))
        study.figures.extend(figs)
        sections.append(group_section(doc, figs, f"study-{i}"))
    cfig = comparison_figure(comp, "study_comparisons", any(g.virtual for g in groups))
    if cfig is not None:
        study.figures.append(cfig)
        sections.append(H.figure_html(cfig, "study-comparisons"))
    defs = "".join(f"<tr><th>{E(k)}</th><td>{E(v)}</td></tr>" for k, v in STUDY_DEFINITIONS)
    study.sections = [
        '<section id="study"><h2>Study: designs and specimens</h2><p class="note">'
        f"{len(groups)} design(s). Numbers also in the *_study.csv beside this page and in "
        "the summary JSON's <code>groups</code>.</p>"
        + "".join(sections)
        + f'<h3>Definitions (study)</h3><table class="kv">{defs}</table></section>'
    ]
    return study


def finite_or_none(x):
    return None if x is None or not math.isfinite(float(x)) else x


def study_run_dirs(run_dirs=(), campaign=None, specimen=None, data=None) -> list[Path]:
    """The run folders of a study: the given ones, a campaign's (DATA/campaigns/NAME/, the
    folders being the truth) and a specimen's (the catalogue's runs of it). Raises BadInput
    with one line when a campaign or specimen has none."""
    from rig.catalogue import Catalogue, data_dir_from
    from rig.errors import BadInput

    dirs = [Path(d) for d in run_dirs or ()]
    if campaign is not None or specimen is not None:
        root = data_dir_from(data)
        if campaign is not None:
            folder = root / "campaigns" / str(campaign)
            found = sorted(p.parent for p in folder.glob("*/manifest.json"))
            if not found:
                raise BadInput(f"--campaign {campaign}: no run folders in {folder}")
            dirs += found
        if specimen is not None:
            rows = Catalogue(root).runs(specimen=str(specimen))
            found = [Path(r["path"]) for r in rows if r.get("path") and Path(r["path"]).is_dir()]
            if not found:
                raise BadInput(f"--specimen {specimen}: no runs of it in the catalogue of {root}")
            dirs += found
    seen, out = set(), []
    for d in dirs:
        key = d.resolve()
        if key not in seen:
            seen.add(key)
            out.append(d)
    return out
