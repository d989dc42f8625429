"""`softbend bench soak`: it runs the ramp beside spinning processes and says how it went."""

from __future__ import annotations

import json
import os
import subprocess
import sys


def test_bench_soak_reports_runs_reasons_and_the_links_margin():
    env = {**os.environ, "SOFTBEND_VIRTUAL_PREDICTION": "paper"}
    cmd = [sys.executable, "-m", "rig", "bench", "soak", "--load", "1", "--runs", "1"]
    cmd += ["--backend", "emulator", "--peak", "5", "--step", "5", "--json"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)
    assert doc["runs"] == 1 and doc["completed"] + doc["aborted"] == 1
    assert doc["load_processes"] == 1 and doc["backend"] == "emulator"
    assert doc["link_priority"].startswith(("SCHED_RR", "normal"))
    run = doc["details"][0]
    assert 0.0 < run["link"]["tx_gap_max_s"] < 60 and run["link"]["heartbeats_sent"] > 0
    assert "soak: run 1/1:" in done.stderr and "link silent at most" in done.stderr
