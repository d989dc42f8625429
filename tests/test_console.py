"""`softbend console`: as a person uses it (issue 11): help, the forms people type, the
device kept alive while armed, the watchdog trip shown, the real state on quit."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
from _firmware_helpers import BACKENDS, started_backend

CODE = (
    "import sys; from rig.cli import OneLineParser; from rig.commands import console; "
    "p = OneLineParser(prog='softbend'); console.register(p.add_subparsers()); "
    "ns = p.parse_args(sys.argv[1:]); sys.exit(ns.func(ns))"
)


@pytest.fixture(scope="module", params=BACKENDS)
def backend(request):
    # the board in a process of its own: one inside the test's process stopped with it
    # under load, and the console then saw no watchdog trip within its 1.5 s
    yield from started_backend(request.param, line="tcp")


def _session(port: str, steps: list[tuple[str, float]]) -> str:
    """Type each line, wait the seconds after it; the whole output."""
    proc = subprocess.Popen(
        [sys.executable, "-c", CODE, "console", port, "--quiet-telemetry"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    for text, wait_s in steps:
        proc.stdin.write(text + "\n")
        proc.stdin.flush()
        time.sleep(wait_s)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    return out


def test_help_and_the_forms_people_type(backend):
    out = _session(
        backend.port, [("help", 0), ("SET 10", 0), ("arm", 0), ("set p 10", 0), ("quit", 0)]
    )
    for cmd in ("ID", "ST", "ARM", "SET P", "SET C", "STREAM", "WD", "LIM", "CAL", "hb on|off"):
        assert cmd in out, cmd
    assert "not sent: SET needs a unit: SET P 10 for 10 kPa, or SET C 10" in out
    assert "[1] OK  state=A" in out
    assert "[2] OK  target=" in out  # lower case is fine
    assert "heartbeats every" in out  # shown when it arms
    assert "closed: device DISARMED, valve vented" in out
    assert backend.pwm_duty() == 0.0


def test_armed_device_stays_alive_while_a_person_types_slowly(backend):
    # the watchdog is 500 ms; the person takes 1.5 s between commands
    out = _session(backend.port, [("ARM", 0), ("SET C 30", 1.5), ("ST", 0.2), ("quit", 0)])
    assert "[2] OK  target=30" in out
    assert "[3] OK  state=A" in out, out
    assert "device now FAULT" not in out


def test_watchdog_trip_is_shown_and_the_real_state_reported_on_quit(backend):
    out = _session(backend.port, [("ARM", 0), ("SET C 30", 0), ("hb off", 1.5), ("quit", 0)])
    assert "automatic heartbeats and status polls off" in out
    assert "(device now FAULT (host-watchdog)" in out, out
    assert "closed: device FAULT (host-watchdog), valve vented" in out
    assert backend.pwm_duty() == 0.0
    _session(backend.port, [("CLR", 0), ("quit", 0)])
