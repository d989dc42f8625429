"""The report's figures, drawn with matplotlib's object API (no pyplot, no backend switch).

Each function returns a `Figure` record holding the PNG bytes and the SVG text; the report
embeds the SVG (vector, prints sharply) and writes both files beside the HTML.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass

import matplotlib
import matplotlib.lines
import numpy as np
import pandas as pd
from matplotlib.figure import Figure as MplFigure

from rig.report.analysis import BAND_PCT, PAPER, Prediction
from rig.report.load import Run

# applied with matplotlib.rc_context() around the drawing, never globally: the report must
# not change the look of anybody else's figures in the same process
RC = {
    "svg.fonttype": "path",  # no font files needed to display the SVG
    "svg.hashsalt": "softbend",  # reproducible SVG ids
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": 8,
    "legend.framealpha": 0.85,
}

UP, DOWN = "#1f77b4", "#d62728"
SIM = "#222222"
PNG_DPI = 130
PAD_IN = 0.12  # margin: constrained layout misplaces a y label beside hidden tick labels
FRAME_PX = 480  # width of a frame in the strip, pixels
BRANCH_STYLE = {"up": (UP, "^", "up"), "down": (DOWN, "v", "down")}


@dataclass
class Figure:
    name: str  # file stem, e.g. "r1_angle_pressure"
    title: str
    caption: str
    png: bytes
    svg: str


def virtual_mark(run: Run) -> str | None:
    """The text every figure of a virtual run carries, or None for measured data."""
    from rig.report.analysis import is_virtual, specimen_label

    if not is_virtual(run):
        return None
    return f"virtual rig: synthetic data, specimen {specimen_label(run)}"


def _mark(fig: MplFigure, mark: str, line: bool = True) -> None:
    """A faint diagonal watermark and (line) the mark's text along the bottom edge."""
    fig.text(
        0.5, 0.5, "VIRTUAL RIG - SYNTHETIC DATA", ha="center", va="center", rotation=18,
        fontsize=26, color="#6a1b9a", alpha=0.13, fontweight="bold", zorder=10,
    )  # fmt: skip
    if not line:
        return
    short = mark if len(mark) <= 150 else mark[:147] + "..."
    fig.text(0.005, 0.004, short, ha="left", va="bottom", fontsize=6.5, color="#6a1b9a")


def _render(
    fig: MplFigure, name: str, title: str, caption: str, mark=None, mark_line=True
) -> Figure:
    if mark:
        _mark(fig, mark, mark_line)
        caption = f"{mark[0].upper()}{mark[1:]}. {caption}"
    png, svg = io.BytesIO(), io.StringIO()
    fig.savefig(
        png, format="png", dpi=PNG_DPI, metadata={"Software": None},
        pil_kwargs={"compress_level": 3},  # a little larger, much faster than the default 6
    )  # fmt: skip
    fig.set_layout_engine("none")  # laid out once by the PNG draw: the SVG keeps that layout
    fig.savefig(svg, format="svg", metadata={"Date": None, "Creator": None})
    return Figure(name, title, caption, png.getvalue(), svg.getvalue())


def _legend(ax, **kw) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kw)


def _new(w=7.5, h=4.2, rows=1, cols=1, fixed=True, **kw):
    """A figure; `fixed`: margins set by hand in inches (a third cheaper to draw than
    constrained layout, and these figures all have the same furniture)."""
    if not fixed:
        fig = MplFigure(figsize=(w, h), layout="constrained")
        fig.get_layout_engine().set(w_pad=PAD_IN, h_pad=PAD_IN)
        return fig, fig.subplots(rows, cols, **kw)
    fig = MplFigure(figsize=(w, h))
    axes = fig.subplots(rows, cols, **kw)
    fig.subplots_adjust(
        left=0.72 / w, right=1 - 0.12 / w, bottom=0.5 / h, top=1 - 0.32 / h,
        hspace=0.5 / h * rows / 2, wspace=0.25,
    )  # fmt: skip
    return fig, axes


def pressure_label(source: str) -> str:
    return {
        "calibrator_kPa": "measured pressure (kPa, calibrator)",
        "valve_monitor_kPa": "measured pressure (kPa, valve monitor - no calibrator)",
        "setpoint_kPa": "pressure setpoint (kPa - nothing measured)",
    }.get(source, "pressure (kPa)")


def _sim_curve(ax, pred: Prediction, label="simulator", color=SIM, band=True):
    p = np.asarray(pred.pressures_kPa, float)
    a = np.asarray(pred.angles_deg, float)
    if not len(p):
        return
    if band:
        ax.fill_between(
            p,
            a * (1 - BAND_PCT / 100),
            a * (1 + BAND_PCT / 100),
            color=color,
            alpha=0.12,
            lw=0,
            label=f"simulator +/-{BAND_PCT:g} %",
        )
    ax.plot(p, a, "-", color=color, lw=1.6, label=label)


def angle_vs_pressure(
    run: Run,
    valid: pd.DataFrame,
    stats: pd.DataFrame,
    pred: Prediction | None,
    row: dict,
    name: str,
) -> Figure:
    fig, ax = _new()
    if pred is not None:
        _sim_curve(ax, pred, label=f"simulator ({pred.source})")
    for direction, (color, marker, label) in BRANCH_STYLE.items():
        pts = valid[valid["direction"] == direction]
        if len(pts):
            ax.plot(
                pts["pressure_kPa"],
                pts["angle_deg"],
                marker,
                color=color,
                ms=4,
                alpha=0.45,
                ls="none",
                label=f"{label}: each step",
            )
        st = stats[stats["direction"] == direction].sort_values("setpoint_kPa")
        if len(st):
            ax.plot(
                st["pressure_kPa"],
                st["angle_mean"],
                "-",
                color=color,
                lw=1.4,
                label=f"{label}: mean over cycles",
            )
            if st["count"].max() > 1:
                ax.fill_between(
                    st["pressure_kPa"],
                    st["angle_mean"] - st["angle_std"],
                    st["angle_mean"] + st["angle_std"],
                    color=color,
                    alpha=0.2,
                    lw=0,
                    label=f"{label}: +/-1 sample s.d. over cycles",
                )
    other = valid[~valid["direction"].isin(list(BRANCH_STYLE))]
    if len(other):
        ax.plot(
            other["pressure_kPa"],
            other["angle_deg"],
            "o",
            color="#7f7f7f",
            ms=4,
            label="other steps",
        )
    if math.isfinite(row.get("slope_deg_per_kPa", math.nan)) and len(valid):
        x = np.array([valid["pressure_kPa"].min(), valid["pressure_kPa"].max()])
        ax.plot(
            x,
            row["intercept_deg"] + row["slope_deg_per_kPa"] * x,
            ":",
            color="#555",
            lw=1,
            label=f"linear fit {row['slope_deg_per_kPa']:.2f} deg/kPa, R^2 {row['r2']:.3f}",
        )
    if row.get("paper_prototype"):
        _paper_star(
            ax, PAPER["max_angle_pressure_kPa"], PAPER["max_angle_deg"], "paper: 34 deg at 25 kPa"
        )
        ax.plot(
            [30.0], [PAPER["sim_angle_30kPa_deg"]], "*", ms=12, color="#ffffff", mec="#ff7f0e",
            mew=1.2, ls="none", label="paper's simulation: 45.4 deg at 30 kPa",
        )  # fmt: skip
    if not len(valid):
        ax.text(
            0.5, 0.5, "no valid angle measured", transform=ax.transAxes, ha="center", color="#b00"
        )
    ax.set_xlabel(pressure_label(row["pressure_source"]))
    ax.set_ylabel("bending angle (deg)")
    ax.set_title(f"Bending angle vs pressure - {run.run_id} ({row['design']})")
    ax.set_xlim(left=min(0, ax.get_xlim()[0]))
    _legend(ax, loc="upper left", fontsize=7.5)
    caption = (
        "Measured bending angle of every step (triangles: up branch, down branch), the mean "
        "over cycles per setpoint with its spread (+/-1 standard deviation), the linear fit, "
        "and the simulator's prediction for this run's design with the +/-10 % band of the "
        "paper's agreement claim."
    )
    return _render(fig, name, "Bending angle vs measured pressure", caption, virtual_mark(run))


def deviation(dev: pd.DataFrame, name: str, mark: str | None = None) -> Figure:
    fig, (ax1, ax2) = _new(h=4.6, rows=2, sharex=True)
    d = dev.reset_index(drop=True)
    x = np.arange(len(d))
    colors = [BRANCH_STYLE.get(v, ("#7f7f7f",))[0] for v in d["direction"]]
    ax1.bar(x, d["dev_deg"].fillna(0), color=colors, width=0.8)
    ax1.axhline(0, color="k", lw=0.8)
    ax1.set_ylabel("measured - sim (deg)")
    ax1.set_title("Deviation from the simulator per step (blue: up, red: down)")
    ax2.axhspan(
        -BAND_PCT, BAND_PCT, color="#2ca02c", alpha=0.12, lw=0, label=f"+/-{BAND_PCT:g} % (paper)"
    )
    ax2.scatter(x, d["dev_pct"], c=colors, s=14, zorder=3)
    ax2.axhline(0, color="k", lw=0.8)
    ax2.set_ylabel("deviation (%)")
    labels = [f"{int(s) if pd.notna(s) else '?'}" for s in d["step"]]
    step = max(1, len(x) // 25)
    ax2.set_xticks(x[::step], labels[::step])
    ax2.set_xlabel("step (in run order)")
    _legend(ax2, loc="best")
    caption = (
        "Measured minus predicted angle at each step's measured pressure, in degrees and in % "
        "of the prediction (where the prediction is at least 1 deg); the green band is the "
        "paper's +/-10 %."
    )
    return _render(fig, name, "Deviation from the simulator", caption, mark)


def pressure_tracking(run: Run, name: str) -> Figure:
    s = run.samples
    fig, (ax1, ax2) = _new(h=4.6, rows=2, sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    t = s["t_s"]
    ax1.plot(t, s["setpoint_kPa"], drawstyle="steps-post", color="k", lw=1.2, label="setpoint")
    for col, color, label, short in (
        ("valve_monitor_kPa", "#9467bd", "valve monitor (A0)", "monitor"),
        ("calibrator_kPa", "#2ca02c", "calibrator", "calibrator"),
    ):
        if s[col].notna().any():
            ax1.plot(t, s[col], color=color, lw=1, label=label)
            ax2.plot(t, s[col] - s["setpoint_kPa"], color=color, lw=1, label=f"{short} - setpoint")
    faults = s["faults"].astype(str).str.strip()
    bad = ~faults.isin(["", "0", "nan", "none", "None", "0x00", "[]"])
    if bad.any():
        ymax = np.nanmax(s[["setpoint_kPa", "valve_monitor_kPa", "calibrator_kPa"]].to_numpy())
        ax1.plot(
            t[bad],
            np.full(int(bad.sum()), ymax if np.isfinite(ymax) else 1.0),
            "x",
            color="#d62728",
            label="fault flagged",
        )
    ax1.set_ylabel("pressure (kPa)")
    ax1.set_title(f"Pressure tracking - {run.run_id}")
    _legend(ax1, loc="upper right")
    ax2.axhline(0, color="k", lw=0.6)
    ax2.set_ylabel("error (kPa)")
    ax2.set_xlabel("time (s)")
    _legend(ax2, loc="upper right")
    caption = (
        "Setpoint, the valve's own monitor output and the calibrator's reading over the run, "
        "and their differences from the setpoint (the ITV2050 is +/-9 kPa, 1 % F.S.)."
    )
    return _render(fig, name, "Pressure tracking over time", caption, virtual_mark(run))


def force_vs_pressure(
    run: Run, f: pd.DataFrame, pred: Prediction | None, row: dict, name: str
) -> Figure:
    fig, ax = _new(h=3.8)
    for direction in f["direction"].unique():
        color, marker, label = BRANCH_STYLE.get(direction, ("#7f7f7f", "o", str(direction)))
        pts = f[f["direction"] == direction]
        ax.plot(
            pts["pressure_kPa"],
            pts["force_N"],
            marker,
            color=color,
            ms=4,
            alpha=0.6,
            ls="none",
            label=label,
        )
    if len(f) and set(f["direction"]) & {"up", "down"}:
        g = f.assign(p=f["pressure_kPa"].round(0)).groupby("p")["force_N"].mean()
        ax.plot(g.index, g.values, "-", color="#444", lw=1.2, label="mean (per 1 kPa)")
    if pred is not None and pred.force:
        p, F = zip(*sorted(pred.force))
        ax.plot(p, F, "-", color=SIM, lw=1.6, label="simulator")
    if row.get("paper_prototype"):
        _paper_star(ax, 25, PAPER["max_force_N"], "paper: 1.3 N at 25 kPa")
    ax.set_xlabel(pressure_label(row["pressure_source"]))
    ax.set_ylabel("blocking force (N)")
    ax.set_title(f"Blocking force vs pressure - {run.run_id}")
    _legend(ax, loc="upper left")
    caption = "Tip force with the tip held where it starts, against the measured pressure."
    return _render(fig, name, "Blocking force vs pressure", caption, virtual_mark(run))


def pick_frames(run: Run, files: list[tuple[int, str]], count: int = 5) -> list[int]:
    """Rows of steps whose frames to show: spread over the first cycle's up branch."""
    rows = [i for i, _ in files]
    s = run.steps
    first = [i for i in rows if s.loc[i, "direction"] == "up"]
    if first:
        c0 = s.loc[first, "cycle"].min()
        first = [i for i in first if s.loc[i, "cycle"] == c0 or pd.isna(c0)]
    pool = first if len(first) >= 2 else rows
    if len(pool) <= count:
        return pool
    idx = np.unique(np.round(np.linspace(0, len(pool) - 1, count)).astype(int))
    return [pool[i] for i in idx]


def frame_strip(
    run: Run, rows: list[int], files: dict[int, str], pressure: pd.Series, name: str
) -> Figure | None:
    import cv2

    images = []
    for i in rows:
        img = cv2.imread(str(run.path / files[i]), cv2.IMREAD_COLOR)
        if img is None:
            continue
        if img.shape[1] > FRAME_PX:  # a camera frame is far larger than its place in the strip
            h = max(1, round(img.shape[0] * FRAME_PX / img.shape[1]))
            img = cv2.resize(img, (FRAME_PX, h), interpolation=cv2.INTER_AREA)
        images.append((i, cv2.cvtColor(img, cv2.COLOR_BGR2RGB)))
    if not images:
        return None
    n = len(images)
    aspect = max(img.shape[0] / img.shape[1] for _, img in images)
    fig = MplFigure(figsize=(7.5, 7.5 / n * aspect + 0.45), layout="constrained")
    fig.get_layout_engine().set(w_pad=PAD_IN, h_pad=PAD_IN)
    axes = np.atleast_1d(fig.subplots(1, n))
    for ax, (i, img) in zip(axes, images):
        ax.imshow(img)
        ax.set_axis_off()
        st = run.steps.loc[i]
        ok = bool(st["angle_ok"])
        text = f"{st['angle_deg']:.1f} deg" if ok else "angle: no result"
        ax.text(
            0.03,
            0.97,
            text,
            transform=ax.transAxes,
            va="top",
            ha="left",
            fontsize=10,
            color="w" if ok else "#ffdddd",
            fontweight="bold",
            bbox={"boxstyle": "round", "fc": "#000000" if ok else "#aa0000", "alpha": 0.7},
        )
        if ok:  # a small protractor: vertical reference and the measured bend
            a = math.radians(float(st["angle_deg"]))
            cx, cy, r = 0.82, 0.08, 0.14
            ax.plot([cx, cx], [cy, cy + r], color="w", lw=2, transform=ax.transAxes)
            ax.plot(
                [cx, cx + r * math.sin(a)],
                [cy, cy + r * math.cos(a)],
                color="#ffbf00",
                lw=2.5,
                transform=ax.transAxes,
            )
        p = pressure.loc[i]
        ax.set_title(
            f"step {int(st['step']) if pd.notna(st['step']) else '?'}: {p:.1f} kPa"
            if pd.notna(p)
            else "pressure ?",
            fontsize=9,
        )
    caption = (
        "Frames at a few steps (first cycle, up branch) with the angle the vision measured drawn "
        "on them; the amber line in the corner shows that angle against the vertical."
    )
    return _render(fig, name, "Frames with the measured angle", caption, virtual_mark(run))


def overlay(
    runs: list[tuple[Run, dict, pd.DataFrame, Prediction | None, pd.DataFrame]], name: str
) -> Figure:
    blocks = [x for x in runs if x[0].manifest.get("kind") == "block"]
    force_runs = blocks or runs  # a ramp's tip is free: its force is not a blocking force
    has_force = any(len(x[4]) for x in force_runs)
    has_angle = any(len(x[2]) for x in runs)
    ncols = int(has_angle) + int(has_force) or 1
    fig, axes = _new(w=7.5, h=4.0 + 0.2 * len(runs), rows=1, cols=ncols, fixed=False)
    axes = list(np.atleast_1d(axes))
    ax = axes[0] if has_angle else None
    fax = axes[-1] if has_force else None
    colors = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    handles = []
    for k, (run, row, valid, pred, f) in enumerate(runs):
        c = colors[k % len(colors)]
        label = f"{run.run_id}: {row['design']}"
        handles.append(matplotlib.lines.Line2D([], [], color=c, marker="o", ms=4, label=label))
        if ax is not None and len(valid):
            g = valid.assign(sp=valid["setpoint_kPa"].round(3)).groupby(["direction", "sp"])
            m = g[["pressure_kPa", "angle_deg"]].mean().reset_index()
            for direction, ls in (("up", "-"), ("down", "--")):
                mm = m[m["direction"] == direction].sort_values("sp")
                if len(mm):
                    ax.plot(mm["pressure_kPa"], mm["angle_deg"], ls, marker="o", ms=3, color=c)
        if ax is not None and pred is not None and len(pred.pressures_kPa):
            ax.plot(pred.pressures_kPa, pred.angles_deg, ":", color=c, lw=1.8)
        if fax is not None and any(run is x[0] for x in force_runs) and len(f):
            fax.plot(f["pressure_kPa"], f["force_N"], "o", ms=3, color=c, alpha=0.7)
            if pred is not None and pred.force:
                p, F_ = zip(*sorted(pred.force))
                fax.plot(p, F_, ":", color=c, lw=1.8)
    handles += [
        matplotlib.lines.Line2D([], [], color="k", ls="-", label="measured, up"),
        matplotlib.lines.Line2D([], [], color="k", ls="--", label="measured, down"),
        matplotlib.lines.Line2D([], [], color="k", ls=":", lw=1.8, label="simulator"),
    ]
    if ax is not None:
        ax.set_xlabel("measured pressure (kPa)")
        ax.set_ylabel("bending angle (deg)")
        ax.set_title("Bending angle, all runs")
    if fax is not None:
        fax.set_xlabel("measured pressure (kPa)")
        fax.set_ylabel("blocking force (N)")
        fax.set_title("Blocking force" + (", block runs" if blocks else ", all runs"))
    marks = [m for m in (virtual_mark(x[0]) for x in runs) if m]
    mark = None
    if marks:
        mark = marks[0] if len(set(marks)) == 1 else "virtual rig: synthetic data (see each run)"
    title = None
    if mark:  # the legend sits at the bottom edge: the mark's line goes into its title
        title = mark if len(mark) <= 110 else mark[:107] + "..."
    fig.legend(
        handles=handles, loc="outside lower center", ncol=2, fontsize=7.5, title=title,
        title_fontsize=6.5,
    )  # fmt: skip
    caption = (
        "Mean angle over cycles per setpoint (solid: up, dashed: down), each run's simulator "
        "prediction (dotted, same colour), and the blocking forces."
    )
    return _render(fig, name, "All runs overlaid", caption, mark, mark_line=False)


def _paper_star(ax, x, y, label: str) -> None:
    """The paper's published number as one star on a figure."""
    ax.plot([x], [y], "*", ms=12, color="#ff7f0e", mec="k", mew=0.5, ls="none", label=label)
