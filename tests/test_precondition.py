"""The precondition kind: cycles until two successive cycles' peak angles agree (or
max_cycles), its steps' phase, the manifest's verdict, and statistics and fits that leave
precondition steps out."""

import json
import shutil
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from rig.errors import BadInput
from rig.kinds import KINDS, cycle_peak_angles, precondition_after_step, precondition_summary
from rig.plan_schema import count_steps
from rig.plans import Plan
from rig.prediction import paper_line
from rig.runner import run_plan
from rig.runs import read_run
from rig.virtual import VirtualRig

FAST = {"dwell_s": 0.3, "settle": {"window_s": 0.3, "max_wait_s": 4.0}}


def test_precondition_plan_is_a_registered_kind():
    assert "precondition" in KINDS and KINDS["precondition"].after_step is not None
    p = Plan.defaults("precondition").apply({"peak_kPa": 25, "until_deg": 0.5, "max_cycles": 5})
    p.validate()
    steps = p.steps()
    assert {s.phase for s in steps} == {"precondition"}
    assert [s.setpoint_kPa for s in steps[:11]] == [0, 5, 10, 15, 20, 25, 20, 15, 10, 5, 0]
    assert max(s.cycle for s in steps) == 4 and len(steps) == count_steps(p) == 51
    assert p.until_deg == 0.5 and p.max_cycles == 5 and not p.frames and p.angle
    assert "until two cycles" in p.describe() or "agree within 0.5 deg" in p.describe()
    # a ramp's steps stay "test"
    assert {s.phase for s in Plan.defaults("ramp").steps()} == {"test"}


def test_precondition_plan_from_toml_and_bad_values(tmp_path):
    f = tmp_path / "pre.toml"
    f.write_text('kind = "precondition"\npeak_kPa = 20.0\nmax_cycles = 3\nuntil_deg = 1\n')
    p = Plan.from_toml(f).validate()
    assert p.kind == "precondition" and p.max_cycles == 3 and p.until_deg == 1.0
    assert max(s.cycle for s in p.steps()) == 2
    with pytest.raises(BadInput, match="max_cycles must be an integer"):
        Plan.defaults("precondition").apply({"max_cycles": 2.5})
    with pytest.raises(BadInput, match="until_deg must be positive"):
        Plan.defaults("precondition").apply({"until_deg": 0})


def _fake_runner(peaks, has_angles=True, until=0.5, max_cycles=5):
    """A runner-shaped object whose rows have the given peak angles, one cycle each."""
    plan = Plan.defaults("precondition").apply(
        {"peak_kPa": 10.0, "step_kPa": 10.0, "until_deg": until, "max_cycles": max_cycles}
    )
    rig = SimpleNamespace(camera=object() if has_angles else None, angle_fn=lambda im: None)
    r = SimpleNamespace(plan=plan, rig=rig, rows=[], events=[])
    r.event = lambda level, msg: r.events.append((level, msg))
    return r, plan.steps(), list(peaks)


def _drive(r, steps, peaks):
    """Feed the hook step by step; the index of the step it stopped after (or None)."""
    for st in steps:
        angle = peaks[st.cycle] if st.setpoint_kPa == 10.0 else 0.0
        row = {
            "step": st.index,
            "cycle": st.cycle,
            "phase": st.phase,
            "setpoint_kPa": st.setpoint_kPa,
            "angle_deg": angle,
            "angle_ok": True,
        }
        r.rows.append(row)
        if precondition_after_step(r, st, row):
            return st.index
    return None


def test_hook_stops_once_two_cycles_agree():
    r, steps, peaks = _fake_runner([30.0, 32.0, 32.3, 32.35, 32.4])
    # steps: 0 10 0 | 10 0 | 10 0 ...: cycle 2 ends at step 6
    stopped = _drive(r, steps, peaks)
    assert stopped == 6
    s = precondition_summary(r)["precondition"]
    assert s["converged"] is True and s["cycles"] == 3
    assert s["peak_angles_deg"] == [30.0, 32.0, 32.3] and s["peak_changes_deg"] == [2.0, 0.3]
    assert any("converged after 3 cycle(s)" in m for _, m in r.events)


def test_hook_runs_max_cycles_when_it_does_not_converge_or_has_no_angles():
    r, steps, peaks = _fake_runner([30.0, 32.0, 34.0, 36.0, 38.0])
    assert _drive(r, steps, peaks) is None
    s = precondition_summary(r)["precondition"]
    assert s["converged"] is False and s["cycles"] == 5 and "not converged" in s["note"]
    r, steps, peaks = _fake_runner([30.0, 30.0, 30.0, 30.0, 30.0], has_angles=False)
    assert _drive(r, steps, peaks) is None  # agreeing angles, but none measured: all cycles
    s = precondition_summary(r)["precondition"]
    assert s["converged"] is None and s["cycles"] == 5 and "no angles" in s["note"]


def test_cycle_peak_angles_uses_the_top_setpoint():
    rows = [
        {"cycle": 0, "setpoint_kPa": 0.0, "angle_deg": 0.1, "angle_ok": True},
        {"cycle": 0, "setpoint_kPa": 25.0, "angle_deg": 34.0, "angle_ok": True},
        {"cycle": 0, "setpoint_kPa": 20.0, "angle_deg": 36.0, "angle_ok": True},  # creep
        {"cycle": 1, "setpoint_kPa": 25.0, "angle_deg": None, "angle_ok": False},
    ]
    assert cycle_peak_angles(rows) == [(0, 34.0), (1, None)]


@pytest.fixture(scope="module")
def pre_runs(tmp_path_factory):
    """Two precondition runs on the twin: one with angles (until 2 deg: stops early), one
    without a camera's angles (runs max_cycles)."""
    out = tmp_path_factory.mktemp("pre")
    pred = paper_line(np.arange(0.0, 30.1, 5.0))
    plan = Plan.defaults("precondition").apply(
        {**FAST, "peak_kPa": 20.0, "step_kPa": 10.0, "until_deg": 2.0, "max_cycles": 4}
    )
    with VirtualRig(backend="twin", prediction=pred) as rig:
        conv = run_plan(rig, plan, out, progress=False)
    plan2 = Plan.defaults("precondition").apply(
        {**FAST, "peak_kPa": 10.0, "step_kPa": 10.0, "max_cycles": 2}
    )
    with VirtualRig(backend="twin", prediction=pred) as rig:
        rig.angle_fn = None  # no vision: no angles
        blind = run_plan(rig, plan2, out, progress=False)
    return conv, blind


def test_precondition_run_converges_and_stops_early(pre_runs):
    res, _ = pre_runs
    assert res.status == "complete", res.reason
    run = read_run(res.path)
    pre = run.manifest["summary"]["precondition"]
    assert pre["converged"] is True and 2 <= pre["cycles"] < 4
    assert run.manifest["summary"]["steps_done"] < run.manifest["summary"]["steps_planned"]
    assert set(run.steps["phase"]) == {"precondition"}
    assert run.manifest["kind"] == "precondition"
    last = run.steps.iloc[-1]
    assert last["setpoint_kPa"] == 0.0 and last["cycle"] == pre["cycles"] - 1
    assert any("precondition converged" in e for e in run.events)


def test_precondition_without_angles_runs_max_cycles_and_says_so(pre_runs):
    _, res = pre_runs
    assert res.status == "complete", res.reason
    run = read_run(res.path)
    pre = run.manifest["summary"]["precondition"]
    assert pre["cycles"] == 2 and pre["converged"] is None and "no angles" in pre["note"]
    assert len(run.steps) == 5  # 0 10 0 10 0
    assert any("precondition without angles" in e for e in run.events)


def test_old_folders_read_phase_as_test(pre_runs, tmp_path):
    from rig.report.load import load_run

    src = pre_runs[0].path
    old = tmp_path / src.name
    shutil.copytree(src, old)
    steps = pd.read_csv(old / "steps.csv")
    steps.drop(columns=["phase"]).to_csv(old / "steps.csv", index=False)
    assert set(read_run(old).steps["phase"]) == {"test"}
    assert set(load_run(old).steps["phase"]) == {"test"}


def test_statistics_leave_precondition_steps_out(pre_runs, tmp_path):
    from rig.report import analysis as A
    from rig.report.load import load_run

    # a precondition run on its own: reported on its cycles, and says what it is
    run = load_run(pre_runs[0].path)
    assert len(A.valid_angle_steps(run)) == len(run.steps)
    row = A.summarize(run, None)
    assert row["precondition"]["converged"] is True
    assert any(m.startswith("a precondition run") for m in A.missing_parts(run))
    # a run whose first cycle is precondition and the rest a test: the first left out
    mixed = tmp_path / "mixed"
    shutil.copytree(pre_runs[0].path, mixed)
    m = json.loads((mixed / "manifest.json").read_text())
    m["kind"] = "ramp"
    (mixed / "manifest.json").write_text(json.dumps(m))
    st = pd.read_csv(mixed / "steps.csv")
    st["phase"] = np.where(st["cycle"] == 0, "precondition", "test")
    st.to_csv(mixed / "steps.csv", index=False)
    run = load_run(mixed)
    n_pre = int((st["cycle"] == 0).sum())
    assert len(A.valid_angle_steps(run)) == len(st) - n_pre
    assert len(A.valid_angle_steps(run, include_precondition=True)) == len(st)
    row = A.summarize(run, None)
    assert row["n_steps"] == len(st) - n_pre and row["precondition_steps_left_out"] == n_pre
    assert f"{n_pre} precondition step(s) left out of the statistics" in A.missing_parts(run)
    # and softbend fit's observations
    from rig.commands.fit import observations_from_runs

    up_test = int(((st["phase"] == "test") & (st["direction"] == "up")).sum())
    obs, _, notes = observations_from_runs([mixed], rubber_law=False)  # the elastic reading
    assert len(obs.angle) == up_test and "precondition steps left out" in notes[-1]
    # the default with precondition steps is the rubber-law reading: the whole history,
    # every step with an angle fitted, each phase's cycle its own group
    obs, _, notes = observations_from_runs([mixed])
    (entries,) = obs.history.values()
    assert len([e for e in entries if isinstance(e, tuple)]) == len(st)
    assert len(obs.angle) == int(st["angle_ok"].astype(str).str.lower().isin(["1", "true"]).sum())
    assert "through the rubber law" in notes[-1] and not obs.reference
    obs, _, _ = observations_from_runs([mixed], include_precondition=True)
    assert len(obs.angle) == int((st["direction"] == "up").sum())
    with pytest.raises(BadInput, match="precondition run is left out of fits"):
        observations_from_runs([pre_runs[0].path])
    obs, _, _ = observations_from_runs([pre_runs[0].path], include_precondition=True)
    assert len(obs.angle) > 0


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "rig", *args], capture_output=True, text=True, timeout=60
    )


def test_cli_precondition_dry_run_and_bad_flags():
    r = _cli(
        "ramp", "--precondition", "--max-cycles", "3", "--until-deg", "1", "--dry-run", "--json"
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["plan"]["kind"] == "precondition" and doc["plan"]["max_cycles"] == 3
    assert doc["plan"]["until_deg"] == 1.0 and doc["plan"]["step_kPa"] == 5.0
    r = _cli("ramp", "--until-deg", "1", "--dry-run")
    assert r.returncode == 2 and "go with --precondition" in r.stderr
    r = _cli("ramp", "--precondition", "--cycles", "3", "--dry-run")
    assert r.returncode == 2 and "--max-cycles, not --cycles" in r.stderr
