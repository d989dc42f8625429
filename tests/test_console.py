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


def _session(port: str, steps: list[tuple[str, float | str]]) -> str:
    """Type each line, then wait: the seconds given, or (a string) until the output shows
    it (at most 20 s: the console, not the test's clock, is what is judged); the output."""
    import threading

    proc = subprocess.Popen(
        [sys.executable, "-c", CODE, "console", port, "--quiet-telemetry"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")))
    reader.start()
    for text, wait in steps:
        proc.stdin.write(text + "\n")
        proc.stdin.flush()
        if isinstance(wait, str):
            deadline = time.monotonic() + 20.0
            while wait not in "".join(lines) and time.monotonic() < deadline:
                time.sleep(0.05)
        else:
            time.sleep(wait)
    proc.stdin.close()
    err = proc.stderr.read()
    proc.wait(timeout=30)
    reader.join(5)
    assert proc.returncode == 0, err
    return "".join(lines)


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
    trip = "(device now FAULT (host-watchdog)"
    out = _session(backend.port, [("ARM", 0), ("SET C 30", 0), ("hb off", trip), ("quit", 0)])
    assert "automatic heartbeats and status polls off" in out
    assert trip in out, out
    assert "closed: device FAULT (host-watchdog), valve vented" in out
    assert backend.pwm_duty() == 0.0
    _session(backend.port, [("CLR", 0), ("quit", 0)])
