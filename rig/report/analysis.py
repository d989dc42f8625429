"""The numbers of the report, computed from a run's steps and samples.

Definitions (also printed in the report):
- measured pressure: the calibrator's reading at the step if the run has one (the valve
  monitor where a step lacks it), else the valve monitor, else (nothing measured in the
  whole run) the setpoint; a step without a reading is left out;
- the statistics use the run's test steps: steps.csv's phase "precondition" (the
  conditioning cycles of a precondition kind, rig.kinds) is left out, except in a run that
  has nothing else (a precondition run is reported on its own cycles, and says so);
- the angle statistics use steps with angle_ok true and a finite angle;
- max angle: the largest measured angle and the measured pressure of that step;
- deg/mm: max angle / the design's tube length L_mm;
- slope and R^2: least-squares line angle = a + b p over all valid steps (both branches,
  every cycle); R^2 = 1 - SS_res / SS_tot;
- spread over cycles: the sample standard deviation (n - 1) of the angle at a setpoint and
  branch over the cycles; none for a setpoint reached in one cycle only;
- hysteresis: for every setpoint reached on both branches, the mean angle on the way down
  minus the mean angle on the way up (means over cycles); the largest absolute difference,
  in deg and in % of the max angle (the study report, rig/report/study.py, gives it per
  cycle as the loop's area and mean gap, with its spread);
- max blocking force: the largest force_N of the steps (of the samples if no step has one);
- deviation from the simulator: the prediction interpolated linearly at each step's measured
  pressure (steps outside the predicted pressure range are not compared); relative
  deviation 100 (measured - predicted) / predicted, only where |predicted| >= 1 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from rig.report.load import Run, finite
from simulator.materials import SHORE_A_TO_E_MPA  # the paper's Table 1 has one home

MIN_SIM_DEG = 1.0  # below this prediction a relative deviation is meaningless
BAND_PCT = 10.0  # the paper's agreement claim

PAPER = {
    "design": "n = 8, Shore 70A (E = 7.02 MPa), L = 80 mm",
    "max_angle_deg": 34.0,
    "max_angle_pressure_kPa": 25.0,
    "angle_per_length_deg_per_mm": 0.43,
    "slope_deg_per_kPa": 34.0 / 25.0,  # derived: the angle is linear in pressure from 0
    "r2": "linear",
    "max_force_N": 1.3,
    "max_force_pressure_kPa": 25.0,
    "max_abs_dev_pct": 10.0,  # "a deviation of less than 10 %"
    "sim_angle_30kPa_deg": 45.4,  # its simulation: "at 0.030 MPa ... up to 45.4 deg"
}


def hardness_label(design: dict) -> str | None:
    for key in ("hardness", "shore", "shore_A"):
        if design.get(key):
            text = str(design[key])
            return text if text.upper().endswith("A") else f"{text}A"
    E = design.get("E_MPa")
    if isinstance(E, int | float):
        for shore, e in SHORE_A_TO_E_MPA.items():
            if abs(E - e) <= 0.01 * e:
                return f"{shore}A"
    return None


def design_label(design: dict) -> str:
    parts = []
    if design.get("n") is not None:
        parts.append(f"n = {design['n']}")
    shore = hardness_label(design)
    if shore:
        parts.append(f"Shore {shore}")
    if isinstance(design.get("E_MPa"), int | float):
        parts.append(f"E = {design['E_MPa']:g} MPa")
    return ", ".join(parts) or "design not recorded"


def is_paper_prototype(design: dict) -> bool:
    n, E, L = design.get("n"), design.get("E_MPa"), design.get("L_mm", 80.0)
    try:
        E_70A = SHORE_A_TO_E_MPA[70]
        return int(n) == 8 and abs(float(E) - E_70A) < 0.05 and abs(float(L) - 80.0) < 0.5
    except (TypeError, ValueError):
        return False


@dataclass
class Prediction:
    """A simulated angle path for one design."""

    pressures_kPa: list[float]
    angles_deg: list[float]
    source: str  # "simulator (cached)", "simulator", "file NAME"
    converged: bool = True
    reason: str | None = None
    design: dict = field(default_factory=dict)
    force: list[tuple[float, float]] = field(default_factory=list)
    fixture: str | None = None  # the blocking force's fixture, if the source names it

    def angle_at(self, pressure_kPa) -> np.ndarray:
        p = np.asarray(self.pressures_kPa, dtype=float)
        a = np.asarray(self.angles_deg, dtype=float)
        x = np.asarray(pressure_kPa, dtype=float)
        out = np.interp(x, p, a) if len(p) else np.full_like(x, np.nan)
        if len(p):
            out = np.where((x >= p.min() - 1e-9) & (x <= p.max() + 1e-9), out, np.nan)
        return out


FREE_TIP_N = 0.05  # a ramp whose tip force stays below this had a free tip


def is_virtual(run: Run) -> bool:
    """Synthetic data: the manifest says so (virtual), or the rig was the virtual one."""
    m = run.manifest
    if isinstance(m.get("virtual"), bool):
        return m["virtual"]
    return (m.get("rig") or {}).get("type") == "virtual"


def specimen_label(run: Run) -> str:
    spec = run.manifest.get("specimen")
    if isinstance(spec, dict) and spec.get("label"):
        return str(spec["label"])
    return (
        "not recorded (a run from before the virtual rig had specimens: its camera drew "
        "the prediction itself)"
    )


def tip_free(run: Run, force: pd.DataFrame) -> bool:
    """A ramp's tip is free unless a force was measured on it (a block run holds it)."""
    if run.manifest.get("kind") == "block":
        return False
    return not len(force) or float(force["force_N"].abs().max()) < FREE_TIP_N


def _has(values) -> bool:
    return len(finite(values)) > 0


def pressure_source(run: Run) -> str:
    if _has(run.steps["calibrator_kPa"]):
        return "calibrator_kPa"
    if _has(run.steps["valve_monitor_kPa"]):
        return "valve_monitor_kPa"
    return "setpoint_kPa"


def _phase(steps: pd.DataFrame) -> pd.Series:
    if "phase" not in steps:
        return pd.Series(["test"] * len(steps), index=steps.index, dtype=object)
    return steps["phase"].astype(str).str.lower().replace({"": "test", "nan": "test"})


def is_precondition_run(run: Run) -> bool:
    return run.manifest.get("kind") == "precondition"


def statistics_steps(run: Run, include_precondition: bool = False) -> pd.DataFrame:
    """The steps the statistics use: precondition steps left out (unless asked for, or the
    run has no other: a precondition run is reported on its own cycles)."""
    s = run.steps
    if include_precondition or not len(s):
        return s
    test = _phase(s) != "precondition"
    if not test.any():
        return s
    return s[test]


def precondition_note(run: Run) -> str | None:
    """One line on the precondition steps of a run: what they are, and whether the
    statistics use them."""
    s = run.steps
    n = int((_phase(s) == "precondition").sum()) if len(s) else 0
    if is_precondition_run(run):
        pre = ((run.manifest.get("summary") or {}).get("precondition")) or {}
        cycles = pre.get("cycles")
        conv = pre.get("converged")
        verdict = (
            "convergence not judged (no angles)"
            if conv is None
            else (
                f"converged: peak angles within {pre.get('until_deg')} deg"
                if conv
                else "not converged"
            )
        )
        return (
            f"a precondition run: {cycles if cycles is not None else '?'} cycle(s) that "
            f"condition the specimen (Mullins softening), {verdict}; its numbers are of the "
            "conditioning cycles, not of a test"
        )
    if n:
        return f"{n} precondition step(s) left out of the statistics"
    return None


def measured_pressure(run: Run, steps: pd.DataFrame | None = None) -> pd.Series:
    src = pressure_source(run)
    steps = run.steps if steps is None else steps
    p = steps[src].astype(float)
    if src == "calibrator_kPa":  # a step without a calibrator reading: the valve monitor
        p = p.fillna(steps["valve_monitor_kPa"])
    # a step without any reading (e.g. a setpoint below the valve's minimum, dwell only)
    # stays NaN: its setpoint is not what the chamber saw
    return p


def valid_angle_steps(run: Run, include_precondition: bool = False) -> pd.DataFrame:
    s = statistics_steps(run, include_precondition).copy()
    s["pressure_kPa"] = measured_pressure(run, s)
    s = s[s["angle_ok"] & s["angle_deg"].notna() & s["pressure_kPa"].notna()]
    return s.reset_index(drop=True)


def frame_files(run: Run) -> list[tuple[int, str]]:
    """(step row index, existing frame path) for steps whose frame file exists."""
    out = []
    for i, rel in enumerate(run.steps["frame"]):
        if rel and rel.lower() != "nan" and (run.path / rel).is_file():
            out.append((i, rel))
    return out


def missing_parts(run: Run) -> list[str]:
    s, smp = run.steps, run.samples
    missing = []
    if len(s) == 0:
        missing.append("no quasi-static steps (steps.csv empty or missing)")
    elif not s["angle_ok"].any():
        if run.manifest.get("kind") == "block":
            missing.append("no bending angle: a blocking-force run holds the tip")
        else:
            missing.append("no valid bending angle at any step")
    if not frame_files(run):
        missing.append("no frames (no images were recorded or none of them is on disk)")
    if not (_has(s["force_N"]) or _has(smp["force_N"])):
        missing.append("no force measurement (no load cell in this run)")
    if not (_has(s["calibrator_kPa"]) or _has(smp["calibrator_kPa"])):
        missing.append(
            "no calibrator: pressures are the valve's own monitor (about +/-9 kPa, 1 % F.S.)"
        )
    if len(smp) == 0:
        missing.append("no time series (samples.csv empty or missing)")
    pre = precondition_note(run)
    if pre:
        missing.append(pre)
    unplaced = int((s["angle_ok"] & measured_pressure(run).isna()).sum()) if len(s) else 0
    if unplaced:
        missing.append(
            f"{unplaced} step(s) with an angle but no pressure reading (left out of the statistics)"
        )
    return missing


def cycle_stats(valid: pd.DataFrame) -> pd.DataFrame:
    """Mean and spread of the angle over cycles, per branch and setpoint."""
    cols = ["direction", "setpoint_kPa", "pressure_kPa", "angle_mean", "angle_std"]
    cols += ["angle_min", "angle_max", "count"]
    if len(valid) == 0:
        return pd.DataFrame(columns=cols)
    v = valid.copy()
    v["sp"] = v["setpoint_kPa"].round(3)
    g = v.groupby(["direction", "sp"], sort=True)
    out = pd.DataFrame(
        {
            "pressure_kPa": g["pressure_kPa"].mean(),
            "angle_mean": g["angle_deg"].mean(),
            # the sample s.d. (n - 1): NaN for a single cycle, which the figure leaves out
            "angle_std": g["angle_deg"].std(ddof=1),
            "angle_min": g["angle_deg"].min(),
            "angle_max": g["angle_deg"].max(),
            "count": g["angle_deg"].size(),
        }
    ).reset_index()
    out = out.rename(columns={"sp": "setpoint_kPa"})
    return out[cols]


def hysteresis(valid: pd.DataFrame) -> tuple[float, float]:
    """(largest |mean down - mean up| over common setpoints in deg, setpoint there)."""
    st = cycle_stats(valid)
    up = st[st["direction"] == "up"].set_index("setpoint_kPa")["angle_mean"]
    down = st[st["direction"] == "down"].set_index("setpoint_kPa")["angle_mean"]
    common = up.index.intersection(down.index)
    if len(common) == 0:
        return math.nan, math.nan
    diff = (down[common] - up[common]).abs()
    return float(diff.max()), float(diff.idxmax())


def linear_fit(p, a) -> tuple[float, float, float]:
    """(slope, intercept, R^2) of a least-squares line a = intercept + slope p."""
    p, a = np.asarray(p, float), np.asarray(a, float)
    if len(p) < 2 or np.ptp(p) == 0:
        return math.nan, math.nan, math.nan
    slope, intercept = np.polyfit(p, a, 1)
    ss_res = float(np.sum((a - (intercept + slope * p)) ** 2))
    ss_tot = float(np.sum((a - a.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else math.nan
    return float(slope), float(intercept), r2


def deviations(valid: pd.DataFrame, pred: Prediction | None) -> pd.DataFrame:
    cols = ["step", "cycle", "direction", "setpoint_kPa", "pressure_kPa", "angle_deg", "force_N"]
    d = valid[cols].copy()
    if pred is None or len(d) == 0:
        d["sim_angle_deg"] = np.nan
    else:
        d["sim_angle_deg"] = pred.angle_at(d["pressure_kPa"].to_numpy())
    d["dev_deg"] = d["angle_deg"] - d["sim_angle_deg"]
    ok = d["sim_angle_deg"].abs() >= MIN_SIM_DEG
    d["dev_pct"] = np.where(ok, 100.0 * d["dev_deg"] / d["sim_angle_deg"], np.nan)
    return d


def force_steps(run: Run) -> pd.DataFrame:
    """(pressure_kPa, force_N, direction, cycle) of the steps, or of the samples if no step has a
    force."""
    s = statistics_steps(run).copy()
    s["pressure_kPa"] = measured_pressure(run, s)
    s = s[s["force_N"].notna() & s["pressure_kPa"].notna()]
    if len(s):
        return s[["pressure_kPa", "force_N", "direction", "cycle"]].reset_index(drop=True)
    smp = run.samples
    p = smp["calibrator_kPa"].fillna(smp["valve_monitor_kPa"])
    if not p.notna().any():
        p = smp["setpoint_kPa"]
    out = pd.DataFrame({"pressure_kPa": p, "force_N": smp["force_N"]})
    out["direction"] = "sample"
    out["cycle"] = np.nan
    return out[out["force_N"].notna() & out["pressure_kPa"].notna()].reset_index(drop=True)


def summarize(run: Run, pred: Prediction | None) -> dict:
    """The summary row of one run (JSON-able; NaN where not measurable)."""
    design = run.design
    used = statistics_steps(run)
    valid = valid_angle_steps(run)
    L = design.get("L_mm", 80.0)
    try:
        L = float(L)
    except (TypeError, ValueError):
        L = 80.0
    row: dict = {
        "run_id": run.run_id,
        "path": str(run.path),
        "status": run.status,
        "reason": run.manifest.get("reason"),
        "kind": run.manifest.get("kind"),
        "design": design_label(design),
        "n": design.get("n"),
        "E_MPa": design.get("E_MPa"),
        "hardness": hardness_label(design),
        "L_mm": L,
        "paper_prototype": is_paper_prototype(design),
        "pressure_source": pressure_source(run),
        "n_steps": int(len(used)),
        "n_cycles": int(used["cycle"].nunique()) if len(used) else 0,
        "precondition_steps_left_out": int(len(run.steps) - len(used)),
        "precondition": ((run.manifest.get("summary") or {}).get("precondition")),
        "n_angles": int(len(valid)),
    }
    if len(valid):
        i = int(valid["angle_deg"].idxmax())
        row["max_angle_deg"] = float(valid.loc[i, "angle_deg"])
        row["max_angle_pressure_kPa"] = float(valid.loc[i, "pressure_kPa"])
        row["angle_per_length_deg_per_mm"] = row["max_angle_deg"] / L
    else:
        row["max_angle_deg"] = row["max_angle_pressure_kPa"] = math.nan
        row["angle_per_length_deg_per_mm"] = math.nan
    row["slope_deg_per_kPa"], row["intercept_deg"], row["r2"] = linear_fit(
        valid["pressure_kPa"], valid["angle_deg"]
    )
    row["hysteresis_deg"], row["hysteresis_setpoint_kPa"] = hysteresis(valid)
    ma = row["max_angle_deg"]
    row["hysteresis_pct"] = (
        100.0 * row["hysteresis_deg"] / ma if ma and math.isfinite(ma) and ma > 0 else math.nan
    )
    f = force_steps(run)
    row["virtual"] = is_virtual(run)
    row["specimen"] = specimen_label(run) if row["virtual"] else None
    row["tip_free"] = tip_free(run, f)
    if len(f) and not row["tip_free"]:
        j = int(f["force_N"].idxmax())
        row["max_force_N"] = float(f.loc[j, "force_N"])
        row["max_force_pressure_kPa"] = float(f.loc[j, "pressure_kPa"])
    else:
        row["max_force_N"] = row["max_force_pressure_kPa"] = math.nan
    d = deviations(valid, pred)
    pct = finite(d["dev_pct"])
    deg = finite(d["dev_deg"])
    row["sim_source"] = pred.source if pred else None
    row["sim_converged"] = pred.converged if pred else None
    row["n_compared"] = int(len(pct))
    row["mean_abs_dev_pct"] = float(np.mean(np.abs(pct))) if len(pct) else math.nan
    row["max_abs_dev_pct"] = float(np.max(np.abs(pct))) if len(pct) else math.nan
    row["mean_dev_pct"] = float(np.mean(pct)) if len(pct) else math.nan
    row["mean_abs_dev_deg"] = float(np.mean(np.abs(deg))) if len(deg) else math.nan
    row["max_abs_dev_deg"] = float(np.max(np.abs(deg))) if len(deg) else math.nan
    row["within_band_fraction"] = float(np.mean(np.abs(pct) <= BAND_PCT)) if len(pct) else math.nan
    row["missing"] = missing_parts(run) + ([] if pred else ["no simulator prediction"])
    from rig.report.paper import quantities

    row.update(quantities(run, pred, valid, f if not row["tip_free"] else f.iloc[0:0], L))
    row["sim_force_at_max_N"] = None
    if pred is not None and pred.force and math.isfinite(row["max_force_N"]):
        fp, ff = zip(*sorted(pred.force))
        row["sim_force_at_max_N"] = float(np.interp(row["max_force_pressure_kPa"], fp, ff))
    return row
