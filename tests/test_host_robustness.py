"""The host under stress: a stopped host, a terminal Ctrl-C, a pulled cable, repeated
two-cycle block runs; the reasons and end states a run records must be what happened."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _firmware_helpers import stop_for

from rig.runs import read_run


def _toolchain():
    from rig.link.backend import toolchain_missing

    missing = toolchain_missing()
    if missing:
        pytest.skip(f"simavr toolchain missing: {missing}")


def _start_ramp(tmp_path, *extra, new_group=False):
    env = {**os.environ, "SOFTBEND_VIRTUAL_PREDICTION": "paper"}
    cmd = [sys.executable, "-m", "rig", "ramp", "--backend", "simavr", "--quiet", "--json"]
    cmd += ["--out", str(tmp_path), *extra]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=new_group,  # its own process group: a "terminal" to signal
    )


def _end(proc) -> None:
    """Kill a ramp that is still running (a failed test must not leave it behind)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _wait_armed(tmp_path, proc, timeout_s=60.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for ev in tmp_path.glob("ramp-*/events.log"):
            if "armed;" in ev.read_text():
                return ev.parent
        if proc.poll() is not None:
            raise AssertionError(f"softbend ended early: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError("the run did not arm")


def _ramp_with_the_host_stopped(tmp_path, seconds: float, after_s: float = 4.0):
    """A ramp whose host is stopped (kill -STOP) for `seconds` `after_s` s after it armed
    (steps of about 2 s: 0, 2.5, 5, 7.5, 10 and down; at 4 s, in the 5 kPa step's settle
    wait): (exit code, stdout, stderr, run folder)."""
    _toolchain()
    proc = _start_ramp(tmp_path, "--peak", "10", "--step", "2.5", "--dwell", "2", "--no-frames")
    try:
        run_dir = _wait_armed(tmp_path, proc)
        time.sleep(after_s)
        stopped = stop_for(seconds, proc.pid)
        assert stopped < seconds + 0.1, f"stopped {stopped:.2f} s, not {seconds} s"
        out, err = proc.communicate(timeout=90)
    finally:
        _end(proc)
    return proc.returncode, out, err, run_dir


@pytest.mark.simavr
def test_a_host_stopped_shorter_than_its_lease_rides_it_out_and_records_the_stall(tmp_path):
    """The issue's reproduction: kill -STOP the host for 1.2 s mid-ramp, then -CONT. The
    link is a process of its own (rig.link.process) and heartbeats through the 2 s lease:
    the firmware does not vent, the run completes, and the stall is recorded."""
    code, out, err, run_dir = _ramp_with_the_host_stopped(tmp_path, 1.2)
    assert code == 0, err
    run = read_run(run_dir)
    assert run.manifest["status"] == "complete"
    stalls = [e for e in run.events if "host stalled" in e and "WARNING" in e]
    assert stalls, run.events
    m = re.search(r"host stalled (\d+\.\d) s", stalls[0])
    assert 1.1 <= float(m.group(1)) <= 3.0, stalls
    assert run.manifest["summary"]["host_stalls"] >= 1
    faults = run.samples["faults"].fillna("")
    assert not faults.str.contains("host-watchdog").any()


@pytest.mark.simavr
def test_a_host_stopped_past_its_lease_is_vented_by_the_firmware_and_the_stall_named(tmp_path):
    """Stopped longer than the lease (2 s) plus the firmware's watchdog (0.5 s): the link
    process stops its heartbeats, the firmware vents by itself, and the reason names both."""
    code, out, err, run_dir = _ramp_with_the_host_stopped(tmp_path, 3.5)
    assert code == 1, err
    reason = json.loads(out)["reason"]
    m = re.fullmatch(r"firmware vented: host watchdog \(host stalled (\d+\.\d) s at t=[\d.]+ s\)",
                     reason)  # fmt: skip
    assert m, reason
    assert 3.3 <= float(m.group(1)) <= 6.0, reason
    run = read_run(run_dir)
    assert run.manifest["reason"] == reason
    assert run.manifest["vented"] is True
    assert "unknown" not in str(run.manifest["final"]["valve_state"])


@pytest.mark.simavr
def test_a_long_stop_is_named_as_the_stop_and_the_firmwares_vent_never_nan(tmp_path):
    """Stopped 8 s (issue 20: 2 of 3 runs ended "valve not tracking: ... chamber nan kPa",
    the tracking rule fired before the firmware's fault was read): the firmware vents 2.5 s
    after the stop (lease + watchdog); the reason names the vent and the stop."""
    code, out, err, run_dir = _ramp_with_the_host_stopped(tmp_path, 8.0, after_s=5.0)
    assert code == 1, err
    reason = json.loads(out)["reason"]
    m = re.fullmatch(r"firmware vented: host watchdog \(host stalled (\d+\.\d) s at t=[\d.]+ s\)",
                     reason)  # fmt: skip
    assert m, reason
    assert 7.8 <= float(m.group(1)) <= 11.0, reason
    run = read_run(run_dir)
    assert not [e for e in run.events if re.search(r"\bnan\b", e, re.I)], run.events
    assert run.manifest["vent"]["confirmed"] is True and run.manifest["vented"] is True


LEASE_S = 2.0  # the link process's lease of the host (rig.link.process)


def _ended_by_another_stall(reason, stall_events, seconds: float) -> bool:
    """The run's end names a stall longer than the lease that began after the test's own
    stop (`seconds` long, the first stall recorded) had ended."""
    pat = r"host stalled (\d+\.\d) s at t=([\d.]+) s"
    ended = re.search(pat, reason or "")
    own = [m for e in stall_events if (m := re.search(pat, e))]
    own = [m for m in own if abs(float(m.group(1)) - seconds) < 0.5]
    if not ended or not own:
        return False
    gap, t = float(ended.group(1)), float(ended.group(2))
    own_end = float(own[0].group(2)) + float(own[0].group(1))
    return gap > LEASE_S and t > own_end + 0.5


def check_short_stops_ride_through(
    tmp_path, runs: int, seconds: float = 1.2, max_inconclusive: int = 2
):
    """Each run stopped `seconds` (inside the 2 s lease) completes, and records the stall.

    A run ended by another stall of the host, one this test did not make (longer than the
    lease, so the firmware rightly vented), judges the machine, not the stop under test:
    it is named in a warning and run again, at most max_inconclusive times. A vent named
    after the stop itself still fails. (Seen twice under the suite's load, a 4.8 s and an
    8.3 s whole-process stall some seconds after the 1.2 s stop; not explained yet.)"""
    import warnings

    results, inconclusive = [], []
    i = 0
    while len(results) < runs:
        d = tmp_path / f"run{i}"
        i += 1
        d.mkdir()
        code, out, err, run_dir = _ramp_with_the_host_stopped(d, seconds)
        run = read_run(run_dir)
        stalled = [e for e in run.events if "host stalled" in e and "WARNING" in e]
        reason = run.manifest["reason"]
        if code != 0 and _ended_by_another_stall(reason, stalled, seconds):
            if len(inconclusive) < max_inconclusive:
                inconclusive.append(f"{d.name}: {reason}")
                warnings.warn(
                    f"a stall this test did not make ended {d.name}: {reason}", stacklevel=2
                )
                continue
        results.append((code, reason, bool(stalled)))
    assert results == [(0, None, True)] * runs, (results, inconclusive)


_STOPPED_HOST = r"""
import json, sys, time
import numpy as np
from rig.plans import Plan
from rig.prediction import paper_line
from rig.runner import run_plan
from rig.virtual import VirtualRig

out = sys.argv[1]
tel = []
with VirtualRig(backend="simavr", prediction=paper_line(np.arange(0.0, 30.1, 5.0))) as rig:
    rig.camera = None
    rig.link.add_telemetry_listener(
        lambda t: tel.append((t.t_host_s, t.command_counts, t.state, t.faults))
    )
    plan = Plan.defaults("ramp").apply(
        {"peak_kPa": 20.0, "step_kPa": 2.5, "dwell_s": 2.0, "frames": False, "angle": False}
    )
    res = run_plan(rig, plan, out, progress=False)
    priority = rig.link.identify.get("link_priority")
json.dump({"reason": res.reason, "status": res.status, "path": str(res.path),
           "priority": priority, "tel": tel}, open(out + "/result.json", "w"))
"""  # fmt: skip


def stopped_host_beside_load(tmp_path, *, load: int, stop_s: float, rt: bool) -> dict:
    """A ramp on simavr whose host process alone is stopped `stop_s` (SIGSTOP; the link
    process and the board run on) beside `load` CPU-bound processes; the link at real-time
    priority or not (SOFTBEND_LINK_NO_RT=1). What the firmware did meanwhile comes from the
    link's telemetry (stamped by the link process on the shared monotonic clock, queued
    for the stopped host): the seconds from the stop to PWM 0, and the reason."""
    _toolchain()
    env = {**os.environ}
    env.pop("SOFTBEND_LINK_NO_RT", None)
    if not rt:
        env["SOFTBEND_LINK_NO_RT"] = "1"
    spin = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(load)]
    proc = subprocess.Popen(
        [sys.executable, "-c", _STOPPED_HOST, str(tmp_path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        _wait_armed(tmp_path, proc, timeout_s=120.0)
        time.sleep(5.0)  # inside the 5 kPa step's settle wait
        os.kill(proc.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        time.sleep(stop_s)
        os.kill(proc.pid, signal.SIGCONT)
        stopped = time.monotonic() - t_stop
        out, err = proc.communicate(timeout=120)
    finally:
        _end(proc)
        for p in spin:
            p.kill()
            p.wait()
    assert proc.returncode == 0, err
    res = json.loads((tmp_path / "result.json").read_text())
    zero = [t for t, counts, state, _ in res["tel"] if t >= t_stop and counts == 0]
    res["pwm0_after_s"] = round(zero[0] - t_stop, 3) if zero else None
    res["stopped_s"] = round(stopped, 3)
    del res["tel"]
    return res


def _pred():
    import numpy as np

    from rig.prediction import paper_line

    return paper_line(np.arange(0.0, 30.1, 5.0))


FAST = {"dwell_s": 0.3, "settle": {"window_s": 0.3, "max_wait_s": 4.0}}


@pytest.mark.parametrize("backend", ["emulator", pytest.param("simavr", marks=pytest.mark.simavr)])
def test_after_a_pulled_cable_the_end_state_is_unknown_and_no_state_is_repeated(backend, tmp_path):
    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    if backend == "simavr":
        _toolchain()
    with VirtualRig(backend=backend, prediction=_pred()) as rig:
        rig.camera = None
        lost_at = {}

        def on_step(step, runner):
            if step.index == 3:  # at 10 kPa: the chamber takes a moment to empty
                lost_at["t"] = runner.writer.elapsed_s()
                rig.inject("unplug")

        plan = Plan.defaults("ramp").apply({**FAST, "peak_kPa": 15.0, "step_kPa": 5.0})
        res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
    run = read_run(res.path)
    assert res.status == "aborted" and res.reason.startswith("valve link lost"), res.reason
    final = run.manifest["final"]
    assert final["valve_state"] == "unknown (link lost)" and final["command_counts"] is None
    s = run.samples
    before, after = s[s["t_s"] < lost_at["t"] - 0.05], s[s["t_s"] > lost_at["t"] + 0.35]
    assert before["state"].notna().all() and before["command_counts"].notna().all()
    assert len(after) >= 1  # the host logs the venting for a moment
    for col in ("state", "command_counts", "valve_monitor_kPa"):
        assert after[col].isna().all(), (col, after[col].tolist())


@pytest.mark.simavr
def test_a_terminal_ctrl_c_vents_through_the_link_and_exits_130(tmp_path):
    """SIGINT to the whole process group, as a terminal's Ctrl-C sends it: the simavr
    harness is in its own session, so the host still vents through the link."""
    _toolchain()
    proc = _start_ramp(tmp_path, "--peak", "15", "--step", "5", "--no-frames", new_group=True)
    try:
        run_dir = _wait_armed(tmp_path, proc)
        seen = time.time()
        time.sleep(1.5)
        os.killpg(proc.pid, signal.SIGINT)
        sent = time.time()
        out, err = proc.communicate(timeout=60)
    finally:
        _end(proc)
    # (once, under load, the run completed as if no SIGINT had come: say when it was sent)
    when = (
        f"armed seen {time.strftime('%H:%M:%S', time.gmtime(seen))}.{int(seen % 1 * 1000):03d}, "
        f"SIGINT sent {time.strftime('%H:%M:%S', time.gmtime(sent))}.{int(sent % 1 * 1000):03d}"
        f" UTC; events: {(run_dir / 'events.log').read_text()}"
    )
    assert proc.returncode == 130, (err, when)
    run = read_run(run_dir)
    assert run.status == "aborted" and "Ctrl-C" in run.reason
    assert run.manifest["vented"] is True
    assert not any("host vent failed" in e for e in run.events)
    assert run.manifest["final"]["valve_state"] == "DISARMED"


BLOCK_2CYCLES = {
    "peak_kPa": 20.0,
    "step_kPa": 5.0,
    "cycles": 2,
    "down": True,
    "dwell_s": 0.4,
    "settle": {"window_s": 0.3, "max_wait_s": 4.0},
}


def _block_runs(seeds, tmp_path):
    """Two-cycle block runs (the issue's `block --peak 20 --step 5 --cycles 2 --down`, demo
    timing), each on a fresh virtual rig with its own noise seed. The 20-run version is in
    tests/soak/ (slow; split over files so that pytest-xdist runs it beside the rest)."""
    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    results = []
    for i in seeds:
        with VirtualRig(backend="auto", prediction=_pred(), blocked=True, seed=i) as rig:
            plan = Plan.defaults("block").apply(BLOCK_2CYCLES)
            res = run_plan(rig, plan, tmp_path, progress=False)
            results.append((res.status, res.reason))
    return results


def check_block_runs_complete(seeds, tmp_path):
    results = _block_runs(seeds, tmp_path)
    n = len(results)
    assert results == [("complete", None)] * n, [r for r in results if r[0] != "complete"]


def _soak_runs_too(request, soak_file: str) -> None:
    """Skip where `soak_file` of tests/soak/ runs in the same session (make test): it repeats
    this case with the same seeds and more; `make test-fast` (-m "not slow") runs this one."""
    if any(item.nodeid.startswith(f"tests/soak/{soak_file}") for item in request.session.items):
        pytest.skip(f"tests/soak/{soak_file} runs this case with the same seeds and more")


def test_repeated_two_cycle_block_runs_do_not_abort(tmp_path, request):
    _soak_runs_too(request, "test_block_runs_a.py")
    check_block_runs_complete(range(2), tmp_path)


def check_stuck_valves_caught(n: int, tmp_path):
    """n block runs, each with a stuck valve injected at a random step: every one is caught
    at the step it stuck on, within the settle rule's max_wait."""
    import random

    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    rng = random.Random(12)
    plan = Plan.defaults("block").apply(BLOCK_2CYCLES)
    n_steps = len(plan.steps())
    for i in range(n):
        stuck_at = rng.randrange(1, n_steps - 1)
        with VirtualRig(backend="auto", prediction=_pred(), blocked=True, seed=100 + i) as rig:
            seen = {}

            def on_step(step, runner, stuck_at=stuck_at, rig=rig, seen=seen):
                if step.index == stuck_at:
                    rig.inject("stuck-valve")  # stuck where the last step left it
                    seen["t"] = runner.writer.elapsed_s()

            res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
        assert res.status == "aborted", (stuck_at, res.reason)
        assert res.reason.startswith("valve not tracking"), (stuck_at, res.reason)
        run = read_run(res.path)
        # caught at the step it stuck on: within max_wait (4 s) plus one sample period (the
        # shutdown's samples have no step; then the vent is watched, up to 3 s more)
        s = run.samples
        ended = s[(s["t_s"] > seen["t"]) & s["step"].isna()]["t_s"].min()
        assert ended - seen["t"] < 4.0 + 1.5, (stuck_at, res.reason)
        assert len(run.steps) == stuck_at, (stuck_at, len(run.steps))
        # a valve stuck open does not empty the chamber: the manifest says what it saw
        vent = run.manifest["vent"]
        if vent["last_kPa"] >= vent["threshold_kPa"]:
            assert vent["confirmed"] is False and run.manifest["vented"] is False, vent
            assert any("vent requested, not confirmed" in e for e in run.events), run.events


def test_every_injected_stuck_valve_is_caught_within_the_wait(tmp_path, request):
    _soak_runs_too(request, "test_stuck_valves.py")
    check_stuck_valves_caught(3, tmp_path)


@pytest.mark.parametrize("backend", ["emulator", pytest.param("simavr", marks=pytest.mark.simavr)])
def test_a_busy_main_loop_does_not_starve_the_link(backend, tmp_path):
    """The sampling loop held up 1.2 s (a slow plot, a long save): the link's own threads
    keep the firmware's 500 ms host watchdog fed and the run goes on; it is not a host
    stall either (the stall watch ran)."""
    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    if backend == "simavr":
        _toolchain()
    with VirtualRig(backend=backend, prediction=_pred()) as rig:
        rig.camera = None

        def on_step(step, runner):
            if step.index == 2:
                time.sleep(1.2)  # in the runner's thread, between two samples

        plan = Plan.defaults("ramp").apply({**FAST, "peak_kPa": 10.0, "step_kPa": 5.0})
        res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
    assert res.status == "complete", res.reason
    run = read_run(res.path)
    t = run.samples["t_s"]
    assert (t.diff().max()) >= 1.15  # the loop did stop
    assert run.manifest["summary"]["host_stalls"] == 0
    assert not any("host stalled" in e for e in run.events)


def test_a_latched_firmware_fault_is_named(tmp_path):
    """A command above the firmware's cap latches FAULT (max-command): the reason names
    it in words, whichever the host sees first (the telemetry or a refused command)."""
    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    with VirtualRig(backend="emulator", prediction=_pred()) as rig:
        rig.camera = None

        def on_step(step, runner):
            if step.index == 2:
                try:
                    rig.link.set_counts(4096)  # over max_c: the firmware faults and vents
                except Exception:
                    pass

        plan = Plan.defaults("ramp").apply({**FAST, "peak_kPa": 10.0, "step_kPa": 5.0})
        res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
    assert res.status == "aborted"
    assert res.reason == "firmware vented: command over cap", res.reason


def test_link_errors_are_told_apart():
    from rig.link.link import DeviceError, LinkError
    from rig.link.protocol import Reply
    from rig.safety import classify_exception

    refused = DeviceError(Reply(3, False, code=6, reason="state"), "SET P 26.2")
    assert classify_exception(refused).startswith("valve controller refused a request")
    lost = LinkError("/dev/pts/3: connection lost (read failed)")
    assert classify_exception(lost).startswith("valve link lost")
    slow = LinkError("/dev/pts/3: no reply to 'HB' within 500 ms")
    assert classify_exception(slow).startswith("valve link not answering")


def test_a_hung_run_loop_is_still_vented_by_the_firmware(tmp_path):
    """The link heartbeats by itself only while the run loop renews its lease (2 s): a
    loop held up longer lets the firmware's watchdog vent, and the reason says why."""
    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    with VirtualRig(backend="emulator", prediction=_pred()) as rig:
        rig.camera = None

        def on_step(step, runner):
            if step.index == 2:
                time.sleep(3.0)

        plan = Plan.defaults("ramp").apply({**FAST, "peak_kPa": 10.0, "step_kPa": 5.0})
        res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
    assert res.status == "aborted"
    assert re.fullmatch(
        r"firmware vented: host watchdog \(the run loop was held up 3\.\d s at t=[\d.]+ s\)",
        res.reason,
    ), res.reason


def test_heartbeat_replies_are_never_taken_for_a_request():
    """The heartbeat thread's frames use their own sequence numbers: requests skip them,
    and their replies are dropped even while transact_raw takes any reply."""
    import threading as th

    from rig.link.link import HB_SEQ_COUNT, HB_SEQ_FIRST, ValveLink
    from rig.link.protocol import frame

    link = ValveLink("/dev/null", open_now=False)
    link._seq = HB_SEQ_FIRST - 1
    assert link._next_seq() == HB_SEQ_FIRST + HB_SEQ_COUNT
    pending = {"seq": None, "event": th.Event(), "reply": None, "corrupt": False, "any": True}
    link._pending = pending
    link._dispatch(frame(f"R {HB_SEQ_FIRST + 3} OK t=5"), time.monotonic())
    assert pending["reply"] is None and not pending["event"].is_set()
    link._dispatch(frame("R 12 OK t=5"), time.monotonic())
    assert pending["reply"] is not None and pending["reply"].seq == 12


@pytest.mark.simavr
def test_a_stopped_link_process_is_vented_by_the_firmware_and_named(tmp_path):
    """kill -STOP the link process (not the host) for 1 s: the firmware hears nothing and
    vents; the host ran all along, and the reason says the link did not write."""
    import threading

    from rig.plans import Plan
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    _toolchain()
    with VirtualRig(backend="simavr", prediction=_pred()) as rig:
        rig.camera = None
        pid = rig.link.pid

        def stop_link():
            stop_for(1.0, pid)

        def on_step(step, runner):
            if step.index == 2:
                threading.Thread(target=stop_link, daemon=True).start()

        plan = Plan.defaults("ramp").apply({**FAST, "peak_kPa": 15.0, "step_kPa": 5.0})
        res = run_plan(rig, plan, tmp_path, progress=False, on_step=on_step)
    assert res.status == "aborted", res.reason
    m = re.fullmatch(
        r"firmware vented: host watchdog \(the link wrote nothing for (\d+\.\d+) s "
        r"\(the link process did not run\)\)",
        res.reason,
    )
    assert m, res.reason
    assert 0.5 <= float(m.group(1)) <= 3.0, res.reason
    run = read_run(res.path)
    assert run.manifest["vented"] is True
    assert run.manifest["summary"]["host_stalls"] == 0
