"""softbend campaign, interrupted: the operator's prompt and end of input, kill -9 in the
middle and Ctrl-C in a run, each resumed with every planned run complete exactly once (a
file of its own beside tests/test_campaign.py, so that pytest-xdist runs the two side by
side)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from test_campaign import QUICK, ROOT, env, folders, softbend, write


def _start_campaign(toml, data, stderr):
    """`softbend campaign run TOML --data DATA --yes --quiet` in the background."""
    return subprocess.Popen(
        [sys.executable, "-m", "rig", "campaign", "run", str(toml), "--data", str(data)]
        + ["--yes", "--quiet"],
        cwd=ROOT,
        env=env(),
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
    )


def test_the_prompt_waits_for_enter_and_end_of_input_ends_cleanly(tmp_path):
    data = tmp_path / "data"
    one = QUICK.format(name="p").replace("repeat = 2", "repeat = 1")
    f = write(tmp_path, one)
    # Enter for the first specimen, then no operator: the campaign ends, as Ctrl-C
    res = softbend("campaign", "run", f, "--data", data, "--quiet", stdin="\n")
    assert res.returncode == 130, res.stderr[-2000:]
    assert "mount specimen Q70" in res.stderr and "Enter to go on" in res.stderr
    state = json.loads((data / "campaigns" / "p" / "campaign.json").read_text())
    assert state["status"] == "interrupted"
    assert [r["status"] for r in state["runs"]] == ["complete", "complete", "pending", "pending"]
    res = softbend("campaign", "run", f, "--data", data, "--quiet", "--resume", stdin="\n")
    assert res.returncode == 0, res.stderr[-2000:]
    assert "resuming: 2 of 4" in res.stderr


def test_kill_9_in_the_middle_and_resume_runs_each_planned_run_once(tmp_path):
    data = tmp_path / "data"
    f = write(tmp_path, QUICK.format(name="k9"))
    state_path = data / "campaigns" / "k9" / "campaign.json"
    proc = _start_campaign(f, data, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:  # two runs complete and the third one going
            try:
                st = json.loads(state_path.read_text())
            except (OSError, ValueError):
                st = {}
            runs = st.get("runs") or []
            if sum(r["status"] == "complete" for r in runs) >= 2 and any(
                r["status"] == "running" for r in runs
            ):
                break
            time.sleep(0.1)
        else:
            pytest.fail("the campaign did not get to its third run")
        time.sleep(1.0)  # inside the third run
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    st = softbend("campaign", "status", "k9", "--data", data, "--json")
    assert json.loads(st.stdout)["status"] == "interrupted"
    res = softbend("campaign", "run", f, "--data", data, "--yes", "--resume", "--quiet")
    assert res.returncode == 0, res.stderr[-3000:]
    state = json.loads(state_path.read_text())
    assert state["status"] == "complete" and state["resumed"] == 1
    ms = folders(data, "k9")
    complete = [m["campaign"]["index"] for m in ms if m["status"] == "complete"]
    assert sorted(complete) == list(range(6))  # each planned run complete exactly once
    killed = [m for m in ms if m["status"] != "complete"]
    assert len(killed) == 1 and "host process" in killed[0]["reason"]
    (third,) = [r for r in state["runs"] if r["index"] == killed[0]["campaign"]["index"]]
    assert [a["status"] for a in third["attempts"]] == ["aborted", "complete"]
    assert third["run_id"] == third["attempts"][1]["run_id"]


def test_ctrl_c_in_a_run_ends_the_campaign_cleanly_and_resume_finishes(tmp_path):
    data = tmp_path / "data"
    f = write(tmp_path, QUICK.format(name="cc").replace("repeat = 2", "repeat = 1"))
    state_path = data / "campaigns" / "cc" / "campaign.json"
    proc = _start_campaign(f, data, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            runs = folders(data, "cc") if (data / "campaigns" / "cc").is_dir() else []
            if runs:
                break
            time.sleep(0.1)
        time.sleep(1.5)  # inside the first run
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-2000:]
    state = json.loads(state_path.read_text())
    assert state["status"] == "interrupted"
    (first,) = folders(data, "cc")[:1]
    assert first["status"] == "aborted" and first["vented"] is True
    assert "Ctrl-C" in first["reason"]
    res = softbend("campaign", "run", f, "--data", data, "--yes", "--resume", "--quiet")
    assert res.returncode == 0, res.stderr[-2000:]
    done = [m["campaign"]["index"] for m in folders(data, "cc") if m["status"] == "complete"]
    assert sorted(done) == [0, 1, 2, 3]
