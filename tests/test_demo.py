"""`softbend demo` end to end (a shorter ramp, the same code path)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rig.runs import read_run

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_demo_writes_both_runs_and_the_report(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rig",
            "demo",
            "--out",
            str(out),
            "--peak",
            "10",
            "--step",
            "5",
            "--backend",
            "emulator",
            "--quiet",
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)  # exactly one JSON document on stdout
    ramp = read_run(doc["runs"]["ramp"]["run_dir"])
    block = read_run(doc["runs"]["block"]["run_dir"])
    assert ramp.status == block.status == "complete"
    assert list(ramp.steps["setpoint_kPa"]) == [0, 5, 10, 5, 0]
    assert ramp.steps["angle_ok"].all()  # vision measured every step's frame
    assert all((ramp.path / f).is_file() for f in ramp.steps["frame"])
    assert block.steps["force_N"].iloc[-1] > block.steps["force_N"].iloc[0]
    assert ramp.manifest["design"] and ramp.manifest["firmware"]["device"] == "softbend"
    report = Path(doc["report"])
    assert report.is_file() and report.parent == out
    assert f"report: {report}" in r.stderr
