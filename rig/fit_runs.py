"""The runs a fit reads: which steps are fitted, grouped and kept as reference.

`observations_from_runs(run_dirs, include_precondition=False, all_cycles=False)` ->
(simulator.fit.Observations, the runs' design dict or None, notes). Used by `softbend fit`
(rig/commands/fit.py, which re-exports it), rig.fit_population and rig.fit_coverage.
"""

from __future__ import annotations

import math
from pathlib import Path


def _number(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _true(v) -> bool:
    return str(v).strip().lower() in ("true", "1", "1.0")


def observations_from_runs(run_dirs, include_precondition: bool = False, all_cycles: bool = False):
    """(Observations, base design dict or None, notes) from the run folders.

    Fitted: the loading ("up") steps of the conditioned cycles, each cycle a replicate group
    ("RUN cycle K"), each step's setpoint its level. Conditioned: steps of phase "test"
    (precondition steps are left out unless include_precondition; then a run of kind
    precondition counts as a ramp); and in a run without precondition steps and with more
    than one cycle, its first cycle conditions the specimen and is left out (all_cycles keeps
    it). Not fitted but kept as reference views (the discrepancy term,
    simulator.fit_intervals): the first loading (the precondition's or the run's first cycle)
    and the unloading ("down") steps of the conditioned cycles."""
    from rig.errors import BadInput
    from rig.runs import read_run
    from simulator.fit import Observations

    obs = Observations()
    designs, notes = [], []
    for d in run_dirs:
        try:
            run = read_run(d)
        except (FileNotFoundError, ValueError) as exc:
            raise BadInput(str(exc)) from None
        kind = run.manifest.get("kind")
        rid = run.manifest.get("run_id") or Path(d).name
        if kind == "precondition" and not include_precondition:
            raise BadInput(
                f"{d}: a precondition run is left out of fits (its cycles condition the "
                "specimen); give ramp or block runs, or --include-precondition"
            )
        if kind not in ("ramp", "block", "precondition"):
            raise BadInput(f"{d}: a {kind} run has nothing to fit (give ramp or block runs)")
        if kind == "precondition":
            kind = "ramp"  # its loading branches: angle against pressure
        if run.status != "complete":
            notes.append(f"{rid}: {run.status} ({run.reason}); its complete steps are used")
        if run.manifest.get("design"):
            designs.append(run.manifest["design"])
        steps = run.steps
        phases = {str(v) for v in steps.get("phase", [])} if len(steps) else set()
        has_pre = "precondition" in phases
        cycles = sorted({int(c) for c in steps["cycle"].dropna()}) if "cycle" in steps else []
        first_pre = (
            min(int(c) for c, ph in zip(steps["cycle"], steps["phase"]) if ph == "precondition")
            if has_pre and "cycle" in steps
            else None
        )
        # the conditioning cycle of a run without precondition steps: its first
        conditioning = (
            cycles[0]
            if kind == "ramp" and not has_pre and len(cycles) > 1 and not all_cycles
            else None
        )
        used = skipped = ref = 0
        for _, st in steps.iterrows():
            p = _number(st.get("calibrator_kPa"))
            if p is None:
                continue
            cyc = _number(st.get("cycle"))
            cyc = int(cyc) if cyc is not None else 0
            label = f"{rid} step {int(st['step'])}"
            up = str(st.get("direction")) == "up"
            pre = str(st.get("phase")) == "precondition"
            a = _number(st.get("angle_deg"))
            angle = a is not None and _true(st.get("angle_ok")) and kind == "ramp"
            std = _number(st.get("calibrator_std_kPa"))
            if (pre and not include_precondition) or cyc == conditioning:
                skipped += 1 if up else 0
                if angle and up and cyc in (first_pre, conditioning):
                    obs.reference.append((p, abs(a), label, "first loading"))
                    ref += 1
                    if std is not None:
                        obs.pressure_std_kPa[label] = std
                continue
            if std is not None:
                obs.pressure_std_kPa[label] = std
            if not up:
                if angle:
                    obs.reference.append((p, abs(a), label, "down branch"))
                    ref += 1
                continue
            obs.group[label] = f"{rid} cycle {cyc}"
            sp = _number(st.get("setpoint_kPa"))
            if sp is not None:
                obs.level_kPa[label] = sp
            if kind == "ramp":
                if angle:
                    obs.angle.append((p, abs(a), label))
                    used += 1
            else:
                f = _number(st.get("force_N"))
                if f is not None:
                    obs.force.append((p, f, label))
                    used += 1
        left = []
        if skipped and has_pre:
            left.append(f"{skipped} precondition steps left out")
        elif skipped:
            left.append(f"{skipped} steps of the conditioning cycle {conditioning} left out")
        if ref:
            left.append(f"{ref} kept as reference (first loading, down branch)")
        notes.append(
            f"{rid}: {kind}, {used} loading steps used" + (f" ({'; '.join(left)})" if left else "")
        )
    base = None
    if designs:
        from simulator import Design

        fields = [f for f in Design.__dataclass_fields__]
        first = {k: designs[0].get(k) for k in fields}
        for other in designs[1:]:
            if {k: other.get(k) for k in fields} != first:
                raise BadInput(
                    "the runs were made on different designs; fit them one design at a time"
                )
        base = designs[0]
    return obs, base, notes
