"""The real firmware in simavr under a saturated serial line (issue 11): for each flood kind
the 1 ms safety tick keeps its promises. Raw pyserial, no ValveLink (its heartbeat would
feed the watchdog). Every bound is in MCU (simulated) time, which the harness never
compresses; the wall clock is reported with the simulation's slip, as in the contract suite.

Default: each flood for 1.5 s; `-m slow` runs the issue's 10 s versions."""

from __future__ import annotations

import random
import threading
import time

import pytest
from _firmware_helpers import make, needs_toolchain, wait_for

from rig.link.protocol import crc16_fast, frame

pytestmark = [pytest.mark.simavr, needs_toolchain]

MON_ZERO_MV = 1000
MON_45_KPA_MV = 1000 + 45 * 4000 / 900
WD_S = 0.500
TICK_S = 0.001


def _flood_bytes(kind: str, n: int, rng: random.Random) -> bytes:
    if kind == "short_lines":
        return b"x\n" * (n // 2)
    if kind == "long_lines":
        return (b"A" * 200 + b"\n") * (n // 201)
    if kind == "random_bytes":  # without '!': that byte is the (separately tested) vent
        return bytes(b if b != 0x21 else 0x20 for b in rng.randbytes(n))
    if kind == "valid_frames":
        out = bytearray()
        seq = 1000
        while len(out) < n:
            out += frame(f"{seq} HB")
            seq = (seq + 1) % 65536
        return bytes(out)
    raise ValueError(kind)


KINDS = ["short_lines", "long_lines", "random_bytes", "valid_frames"]


class Sim:
    """The harness's MCU-time stamps, through the simavr back end."""

    def __init__(self, backend):
        self.b = backend

    def pwm(self) -> tuple[float, float]:
        return self.b.pwm_changed_sim()  # duty, simulated time of the last change

    def set_a0(self, mV: float) -> float:
        return self.b.set_analog_mV(0, mV)  # simulated time applied

    def time(self) -> dict:
        return self.b.sim_time()

    def wait_rx_idle(self, timeout_s: float = 30.0) -> dict:
        """Until every host byte has entered the UART (the pty and the harness FIFO are empty)."""
        deadline = time.monotonic() + timeout_s
        last = self.time()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            now = self.time()
            if now["rx_bytes"] == last["rx_bytes"]:
                return now
            last = now
        raise AssertionError("the harness kept receiving")


class Port:
    """Raw serial (pyserial's socket:// line to the harness) with a reader thread that
    keeps every byte."""

    def __init__(self, url: str):
        import serial

        self.s = serial.serial_for_url(url, timeout=0.05, write_timeout=60)
        self.buf = bytearray()
        self.lock = threading.Lock()
        self.stop = False
        self.t = threading.Thread(target=self._read, daemon=True)
        self.t.start()

    def _read(self):
        while not self.stop:
            data = self.s.read(4096)
            if data:
                with self.lock:
                    self.buf += data

    def request(self, seq: int, body: str, timeout_s: float = 2.0) -> str:
        mark = len(self.buf)
        self.s.write(frame(f"{seq} {body}"))
        prefix = f"R {seq} ".encode()

        def found():
            with self.lock:
                for line in bytes(self.buf[mark:]).split(b"\n")[:-1]:
                    if line.startswith(prefix):
                        return line.decode()
            return None

        line = wait_for(found, timeout_s)
        assert line, f"no reply to {body!r}"
        return line

    def close(self):
        self.stop = True
        self.t.join(2)
        self.s.close()


def _lines_are_whole(data: bytes) -> tuple[int, int]:
    """(good, bad): every complete line must be a frame with its CRC (whole or not at all)."""
    good = bad = 0
    for line in data.split(b"\n")[:-1]:
        if not line:
            continue
        body, star, crc = line.rpartition(b"*")
        if star and len(crc) == 4 and int(crc, 16) == crc16_fast(body):
            good += 1
        else:
            bad += 1
    return good, bad


@pytest.fixture(scope="module")
def sim():
    from rig.link.backend import start_backend

    make("all")
    make("sim-build")
    # loopback TCP, not a pty: a pty's writes wait for a kernel worker at normal priority,
    # which a loaded machine starved past the 500 ms watchdog mid-flood (the firmware then
    # vented, rightly, for a silence the test did not mean); TCP delivers in the writer's
    # own (real-time) context
    backend = start_backend("simavr", line="tcp")
    yield backend
    backend.stop()


def _arm(port: Port, sim: Sim, seq: int):
    sim.set_a0(MON_ZERO_MV)
    port.request(seq, "VENT")
    port.request(seq + 1, "CLR")
    port.request(seq + 2, "WD 500")
    port.request(seq + 3, "STREAM 0")
    assert " OK " in port.request(seq + 4, "ARM")
    assert "target=60" in port.request(seq + 5, "SET C 60")
    assert wait_for(lambda: sim.pwm()[0] > 0, 1.0)


LINE_BYTES_PER_S = 16e6 / 1500  # the harness feeds simavr one byte per 93.75 us


# The flood's writer: a process of its own at real-time priority where permitted (as the
# simavr harness is), writing on this test's own connection to the harness (the socket's
# fd passed down: the harness takes one host at a time). A writer in this
# (normal-priority) process was starved for more than the 500 ms watchdog on a loaded
# machine: the line fell silent mid-flood and the firmware vented, rightly, for a silence
# the test did not mean. It starts, takes its bytes and says "ready" before the test's last
# request: a Python start-up on a loaded machine can itself outlast the watchdog.
_WRITER = """
import os, select, sys
from rig.link.priority import ask_for_priority
ask_for_priority(None)
fd = int(sys.argv[1])  # non-blocking, shared with the test's reader: wait, never block
n = int(sys.stdin.buffer.readline())
data = sys.stdin.buffer.read(n)
print("ready", flush=True)
sys.stdin.buffer.readline()  # go
view = memoryview(data)
while view:
    select.select([], [fd], [], 1.0)
    try:
        view = view[os.write(fd, view):]
    except BlockingIOError:
        pass
"""


class Flood:
    """`seconds` of line time of data (repeated as needed), then `tail`, written by a
    real-time writer process that is started and loaded here and writes on go(). The
    socket takes the bytes at once and the harness delivers them at line rate, so
    `during` = (t, fn) runs fn from a timer t seconds after go()."""

    def __init__(self, port: Port, data: bytes, seconds: float, tail: bytes = b""):
        import subprocess
        import sys

        n = int(seconds * LINE_BYTES_PER_S)
        blob = (data * (n // len(data) + 1))[:n] + tail
        self.seconds = seconds
        fd = port.s._socket.fileno()  # pyserial's socket:// object keeps its socket here
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(fd)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            pass_fds=(fd,),
        )
        try:
            self.proc.stdin.write(b"%d\n" % len(blob) + blob)
            self.proc.stdin.flush()
            assert self.proc.stdout.readline().strip() == b"ready", "the flood writer died"
        except BaseException:
            self.proc.kill()
            raise

    def go(self, during=None) -> None:
        timer = threading.Timer(during[0], during[1]) if during else None
        try:
            self.proc.stdin.write(b"go\n")
            self.proc.stdin.close()
            if timer:
                timer.start()
            rc = self.proc.wait(timeout=self.seconds * 3 + 60)
            assert rc == 0, f"the flood writer exited {rc}"
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            if timer:
                timer.join()


def _run_flood_kind(backend, kind: str, seconds: float):
    sim = Sim(backend)
    rng = random.Random(11)
    data = _flood_bytes(kind, 40_000, rng)
    if kind == "valid_frames":
        # end on a whole frame: the bytes after the last newline would start a torn line
        data = data[: data.rfind(b"\n") + 1]
    port = Port(backend.port)
    try:
        port.s.write(b"\n")
        resets0 = sim.time()["resets"]
        # 1. host silence: the last valid frame is the HB before the flood, or the flood's
        #    last frame; the vent follows 500 ms + at most 2 ticks after it in MCU time
        # valid frames: end any torn frame, then one whole valid frame, the last valid byte
        # (written by the flood's writer: a late write from here would be a silence)
        flood = Flood(
            port, data, seconds, tail=b"\n" + frame("999 HB") if kind == "valid_frames" else b""
        )
        _arm(port, sim, 1)
        port.request(10, "HB")
        last_valid = sim.time()["rx_last_s"]
        slip0 = sim.time()["slip_s"]
        mark = len(port.buf)
        flood.go()
        idle = sim.wait_rx_idle()
        if kind == "valid_frames":
            last_valid = idle["rx_last_s"]
        assert wait_for(lambda: sim.pwm()[0] == 0.0, 2.0)
        vent_sim = sim.pwm()[1]
        silence_ms = (vent_sim - last_valid) * 1000
        port.s.write(b"\n")
        st = port.request(11, "ST")
        assert "state=F faults=01 " in st, st
        good, bad = _lines_are_whole(bytes(port.buf[mark:]))
        # 2. overpressure during the flood: 45 kPa on A0, vented within 10 ms (MCU time)
        flood = Flood(port, data, min(seconds, 1.0))
        _arm(port, sim, 20)
        applied = {}
        flood.go(during=(0.2, lambda: applied.setdefault("t", sim.set_a0(MON_45_KPA_MV))))
        sim.wait_rx_idle()
        assert wait_for(lambda: sim.pwm()[0] == 0.0, 2.0)
        over_ms = (sim.pwm()[1] - applied["t"]) * 1000
        port.s.write(b"\n")
        st = port.request(30, "ST")
        sim.set_a0(MON_ZERO_MV)
        t = sim.time()
        info = (
            f"{kind} {seconds} s: host-silence vent {silence_ms:.1f} ms after the last valid "
            f"frame (MCU), overpressure vent {over_ms:.1f} ms, lines whole {good} / broken "
            f"{bad}, slip {t['slip_s'] - slip0:.3f} s, {st}"
        )
        print(info)
        assert "faults=04" in st or "faults=05" in st, info
        assert WD_S * 1000 < silence_ms <= (WD_S + 2 * TICK_S) * 1000 + 0.2, info
        assert 0 < over_ms <= 10.0, info
        assert t["resets"] == resets0, info  # no watchdog reset, no crash
        assert bad == 0 and t["tx_lost"] == 0, info
        return silence_ms, over_ms
    finally:
        port.close()


@pytest.mark.parametrize("kind", KINDS)
def test_flood_keeps_the_safety_tick(sim, kind):
    _run_flood_kind(sim, kind, 1.5)


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
def test_flood_keeps_the_safety_tick_10s(sim, kind):
    _run_flood_kind(sim, kind, 10.0)
