"""The runs a fit reads: which steps are fitted, grouped and kept as reference.

`observations_from_runs(run_dirs, include_precondition=False, all_cycles=False,
rubber_law=None)` -> (simulator.fit.Observations, the runs' design dict or None, notes).
Used by `softbend fit` (rig/commands/fit.py, which re-exports it), rig.fit_population and
rig.fit_coverage.

Two readings. The rubber-law reading (simulator.fit_law; the default, rubber_law=None, when
every ramp run holds its own first loading: precondition steps): every step's reading in
order is the history the law is driven through, every step with an angle is fitted (first
loading, conditioned cycles, both branches), each phase's cycle a replicate group. The
elastic reading (rubber_law=False, or a ramp run without precondition steps): below.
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


DEFAULT_STEP_S = 2.9  # a step's duration where steps.csv has no t_end_s (Plan.estimate)
LAW_KINDS = ("ramp", "precondition")  # the runs whose history the rubber law is driven through


def observations_from_runs(
    run_dirs,
    include_precondition: bool = False,
    all_cycles: bool = False,
    rubber_law: bool | None = None,
):
    """(Observations, base design dict or None, notes) from the run folders.

    rubber_law: True, False or None (auto: True when the runs hold the specimen's first
    loading, a precondition run or precondition steps, and no include_precondition /
    all_cycles asks for the elastic reading's choices). The rubber-law reading: _law_history.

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
    runs = []
    for d in run_dirs:
        try:
            runs.append((d, read_run(d)))
        except (FileNotFoundError, ValueError) as exc:
            raise BadInput(str(exc)) from None
    law_runs = [(d, r) for d, r in runs if r.manifest.get("kind") in LAW_KINDS]
    if rubber_law is None:
        rubber_law = (
            any(r.manifest.get("kind") == "ramp" for _, r in law_runs)
            and any(
                r.manifest.get("kind") == "precondition" or _has_precondition(r.steps)
                for _, r in law_runs
            )
            and not (include_precondition or all_cycles)
        )
    if rubber_law and law_runs:
        notes += _law_history(obs, law_runs)
        designs += [r.manifest["design"] for _, r in law_runs if r.manifest.get("design")]
    for d, run in runs:
        if rubber_law and run.manifest.get("kind") in LAW_KINDS:
            continue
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


def _has_precondition(steps) -> bool:
    if len(steps) == 0 or "phase" not in steps:
        return False
    return "precondition" in {str(v) for v in steps["phase"]}


def _started(run) -> str:
    return str(run.manifest.get("started_utc") or "")


def _seconds_between(earlier: str | None, later: str | None) -> float | None:
    from datetime import datetime

    try:
        a = datetime.fromisoformat(str(earlier).replace("Z", "+00:00"))
        b = datetime.fromisoformat(str(later).replace("Z", "+00:00"))
    except ValueError:
        return None
    return max(0.0, (b - a).total_seconds())


def _law_history(obs, law_runs) -> list[str]:
    """The rubber-law reading of the ramp and precondition runs, one history in the order
    they were started: each run's steps (their readings and durations), between runs the
    rest (a Rest of the gap between one run's end and the next's start; the law's recovery),
    or, where a virtual run's manifest records the rubber memory it began from, a Restart
    from it (the twin forgets an unregistered specimen between runs). The first run starts
    from its recorded memory or from virgin rubber. Returns the notes."""
    from simulator.rubber import Rest, Restart

    ordered = sorted(law_runs, key=lambda dr: _started(dr[1]))
    history: list = []
    notes = []
    prev = None
    for d, run in ordered:
        rid = run.manifest.get("run_id") or Path(d).name
        spec = run.manifest.get("specimen")
        if isinstance(spec, dict) and "memory" in spec:  # the twin's own record
            history.append(Restart(_memory(spec["memory"])))
            start = "its recorded rubber memory" if spec["memory"] else "virgin rubber (recorded)"
        elif prev is None:
            start = "virgin rubber (assumed: the first run given is the specimen's first load)"
        else:
            gap = _seconds_between(prev.manifest.get("ended_utc"), run.manifest.get("started_utc"))
            history.append(Rest(gap or 0.0))
            start = f"the previous run after a {gap or 0.0:.0f} s rest"
        notes.append(_law_run(obs, rid, run, history, start))
        prev = run
    obs.history[ordered[0][1].manifest.get("run_id") or Path(ordered[0][0]).name] = history
    return notes


def _memory(mem):
    from rig.specimen import Memory

    if not isinstance(mem, dict) or not mem.get("p_max_kPa"):
        return None
    return Memory(p_max_kPa=float(mem["p_max_kPa"]), cyclic=float(mem.get("cyclic") or 0.0))


def _law_run(obs, rid: str, run, history: list, start: str) -> str:
    """One run's steps into the history and its angles into obs; returns its note."""
    steps = run.steps
    prev_end = None
    used, groups = 0, set()
    timed = "t_end_s" in steps
    kind = run.manifest.get("kind")
    for _, st in steps.iterrows():
        p = _number(st.get("calibrator_kPa"))
        if p is None:
            continue
        label = f"{rid} step {int(st['step'])}"
        end = _number(st.get("t_end_s")) if timed else None
        if end is not None and prev_end is not None and end > prev_end:
            duration = end - prev_end
        elif end is not None and prev_end is None:
            begun = _number(st.get("t_start_s"))
            duration = end - begun if begun is not None and end > begun else DEFAULT_STEP_S
        else:
            duration = DEFAULT_STEP_S
        prev_end = end if end is not None else prev_end
        history.append((label, float(duration), float(p)))
        std = _number(st.get("calibrator_std_kPa"))
        if std is not None:
            obs.pressure_std_kPa[label] = std
        a = _number(st.get("angle_deg"))
        if a is None or not _true(st.get("angle_ok")):
            continue
        cyc = _number(st.get("cycle"))
        phase = st.get("phase") if isinstance(st.get("phase"), str) else kind
        group = f"{rid} {phase} cycle {int(cyc) if cyc is not None else 0}"
        obs.group[label] = group
        groups.add(group)
        sp = _number(st.get("setpoint_kPa"))
        if sp is not None:
            obs.level_kPa[label] = sp
        obs.angle.append((p, abs(a), label))
        used += 1
    return (
        f"{rid}: {kind}, {used} steps fitted through the rubber law ({len(groups)} cycles, "
        f"both branches; from {start}"
        + ("" if timed else f"; no step times, each step taken as {DEFAULT_STEP_S:g} s")
        + ")"
    )
