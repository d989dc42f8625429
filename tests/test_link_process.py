"""rig.link.process.LinkProcess: the ValveLink in a process of its own, tried as a hostile
host would: a host that holds the interpreter lock, a host killed with -9, a link process
killed with -9, a terminal's Ctrl-C."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest
from _firmware_helpers import stop_for

from rig.link.backend import start_backend
from rig.link.link import DeviceError, LinkError, ValveLink
from rig.link.process import LinkProcess


def _simavr(line="pty"):
    from rig.link.backend import start_backend, toolchain_missing

    missing = toolchain_missing()
    if missing:
        pytest.skip(f"simavr toolchain missing: {missing}")
    return start_backend("simavr", line=line)


def _backend(kind):
    from rig.link.backend import start_backend

    if kind == "simavr":
        return _simavr()
    return start_backend("emulator", line="tcp" if kind == "emulator-tcp" else "pty")


def _until(pred, timeout_s: float, period_s: float = 0.01):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(period_s)
    return pred()


# emulator-tcp: the emulator in a process of its own on a TCP line, as the virtual rig runs it
BACKENDS = ["emulator", "emulator-tcp", pytest.param("simavr", marks=pytest.mark.simavr)]


@pytest.mark.parametrize("kind", BACKENDS)
def test_the_link_process_speaks_the_valvelinks_api(kind):
    backend = _backend(kind)
    try:
        with LinkProcess(backend.port) as link:
            assert link.identify["device"] and link.identify["watchdog_ms"] == 500
            assert link.pid != os.getpid() and link.alive
            seen = []
            link.add_telemetry_listener(seen.append)
            assert link.set_stream_hz(50) == 50
            link.arm()
            assert link.set_pressure_kPa(10.0) > 0
            assert _until(lambda: len(seen) >= 20, 5.0)
            # stamped when the link process read them, in this process's monotonic clock
            stamps = [t.t_host_s for t in seen]
            assert stamps == sorted(stamps) and 0 < time.monotonic() - stamps[-1] < 1.0
            assert link.status()["state"] == "ARMED"
            with pytest.raises(LinkError, match="outside 0..30"):
                link.set_pressure_kPa(40.0)  # refused before it is sent, as ValveLink does
            with pytest.raises(DeviceError) as err:
                link.request("ZAP")  # the firmware's ERR comes back as the same exception
            assert err.value.code == 4 and err.value.reply.ok is False
            assert link.stats["telemetry_received"] >= 20
            link.vent()
        assert not link.alive
    finally:
        backend.stop()


def _hold_the_interpreter_lock(seconds: float) -> float:
    """One C call that keeps the GIL (a big-integer power) for about 1.5 x `seconds`: no
    other thread of this process runs until it returns, as a busy host's long call would.
    (A loop of growing powers let the heartbeat thread in between its calls: under load
    the gaps came out under the watchdog's 0.5 s.) Sized from the quickest of three short
    calls: Karatsuba time grows as n ** 1.585."""
    n, t = 20_000, 0.0
    while t < 0.02:
        n *= 2
        t = min(_timed_power(n) for _ in range(3))
    n = int(n * (1.5 * seconds / t) ** (1 / 1.585))
    return _timed_power(n)


def _timed_power(n: int) -> float:
    t0 = time.monotonic()
    _ = 7**n  # noqa: F841 (the point is the time it holds the lock)
    return time.monotonic() - t0


@pytest.mark.simavr
@pytest.mark.parametrize("opener", [LinkProcess, ValveLink], ids=["process", "thread"])
def test_a_host_that_holds_the_interpreter_lock_starves_only_an_in_process_link(opener):
    """The reason for the link process: with the link's threads in the host, a call that
    holds the GIL for a second keeps the heartbeat from running and the firmware vents; in
    its own process the heartbeat goes on. (In-process, a heartbeat caught inside
    pyserial's write when the lock was taken finds its 1 s write timeout expired when it
    gets the lock back: the link dies of "Write timeout"; the firmware vented all the same.)"""
    backend = _simavr()
    try:
        with opener(backend.port) as link:
            link.arm()
            link.set_pressure_kPa(10.0)
            held = _hold_the_interpreter_lock(1.2)
            assert held >= 1.0
            if opener is LinkProcess:
                status = link.status()
                assert status["state"] == "ARMED" and not status["fault_names"], status
            else:
                assert backend.pwm_duty() == 0.0, held  # the firmware's watchdog vented
                try:
                    status = link.status()
                except LinkError as exc:
                    assert "Write timeout" in str(exc), exc
                else:
                    assert "host-watchdog" in status["fault_names"], (held, status)
    finally:
        backend.stop()


_HOST = """
import sys, time
from rig.link.process import LinkProcess
link = LinkProcess(sys.argv[1])
link.arm(); link.set_pressure_kPa(15.0)
print(link.pid, flush=True)
time.sleep(60)
"""


@pytest.mark.simavr
def test_a_host_killed_with_minus_9_is_vented_by_its_link_process_at_once():
    backend = _simavr()
    try:
        host = subprocess.Popen(
            [sys.executable, "-c", _HOST, backend.port], stdout=subprocess.PIPE, text=True
        )
        child = int(host.stdout.readline())
        assert _until(lambda: backend.pwm_duty() > 0.0, 5.0)
        host.kill()
        host.wait()
        t_kill = time.monotonic()
        # the link process sees the socket close, vents and disarms: sooner than the
        # firmware's own 500 ms watchdog would
        assert _until(lambda: backend.pwm_duty() == 0.0, 2.0, 0.002)
        vented_after = time.monotonic() - t_kill
        assert vented_after < 0.45, vented_after
        assert _until(lambda: not os.path.exists(f"/proc/{child}"), 5.0), "link process left"
    finally:
        backend.stop()


@pytest.mark.simavr
@pytest.mark.parametrize("line", ["pty", "tcp"])
def test_a_killed_link_process_is_a_lost_link_and_the_host_vents_through_the_port(line):
    """Over the pty and over the TCP line the virtual rig's runs use (the harness takes the
    host's direct connection once the link process has left)."""
    backend = _simavr(line)
    try:
        link = LinkProcess(backend.port)
        try:
            link.arm()
            link.set_pressure_kPa(15.0)
            assert _until(lambda: backend.pwm_duty() > 0.0, 5.0)
            os.kill(link.pid, signal.SIGKILL)
            assert _until(lambda: not link.alive, 2.0)
            with pytest.raises(LinkError, match=r"link process ended \(killed by signal 9\)"):
                link.status()
            # the host wrote the real-time vent byte to the port itself, and saw it work
            assert _until(lambda: backend.pwm_duty() == 0.0, 1.0, 0.002)
            assert _until(lambda: link.direct_vent, 5.0)["outcome"] == "vented"
            link.vent_now()  # and can again, straight to the port
        finally:
            link.close()
    finally:
        backend.stop()


def test_the_link_process_is_out_of_the_terminals_reach():
    from rig.link.backend import start_backend

    backend = start_backend("emulator")
    try:
        with LinkProcess(backend.port) as link:
            assert os.getsid(link.pid) != os.getsid(0)  # Ctrl-C's SIGINT goes to the host
            assert os.getpgid(link.pid) != os.getpgrp()
    finally:
        backend.stop()


def test_a_port_that_is_not_there_is_one_line_and_no_process_left():
    with pytest.raises(LinkError, match="cannot open /dev/ttyNoSuchDevice") as err:
        LinkProcess("/dev/ttyNoSuchDevice")
    assert "\n" not in str(err.value)


@pytest.mark.simavr
def test_the_harness_tcp_line_is_the_same_firmware_through_pyserial_and_takes_the_next_host():
    backend = _simavr("tcp")
    try:
        assert backend.port.startswith("socket://127.0.0.1:")
        with ValveLink(backend.port) as link:  # pyserial's socket:// handler
            assert link.identify["watchdog_ms"] == 500
            link.arm()
            link.set_counts(100)
            assert _until(lambda: backend.pwm_duty() > 0, 2.0)
        # leaving vented and disarmed; the harness takes the next host on the same line
        assert _until(lambda: backend.pwm_duty() == 0.0, 1.0)
        with ValveLink(backend.port) as link:
            assert link.status()["state"] == "DISARMED"
    finally:
        backend.stop()


def test_the_emulator_in_its_own_process_keeps_its_clock_while_the_host_holds_the_lock():
    """The virtual rig's emulator runs in a process of its own (start_backend("emulator",
    line="tcp")): its 1 ms tick and host watchdog go on while this process holds the
    interpreter lock, so a silent host is vented on time, as a real Nano would; it takes
    the next host once one leaves; and it quits when its host closes its control pipe."""
    from rig.link.backend import start_backend

    backend = start_backend("emulator", line="tcp")
    try:
        assert backend.port.startswith("socket://127.0.0.1:") and backend.proc.pid != os.getpid()
        link = ValveLink(backend.port, heartbeat_s=0.1)
        link.arm()
        assert link.set_pressure_kPa(10.0) > 0
        assert _until(lambda: backend.pwm_duty() > 0, 2.0)
        held = _hold_the_interpreter_lock(1.2)  # (almost) no heartbeat leaves meanwhile
        let_go = time.monotonic()
        assert held >= 1.0
        # the board vented by its own clock while we held the lock, not when we let go
        assert backend.pwm_duty() == 0.0
        vented_at = backend.pwm_changed_at()
        assert vented_at < let_go, f"vented {vented_at - let_go:.3f} s after we let go"
        link.close()
        second = ValveLink(backend.port)  # the next host on the same line
        assert "host-watchdog" in str(second.status().get("fault_names"))
        second.close()
    finally:
        backend.stop()
    assert backend.proc.wait(5) == 0


@pytest.mark.simavr
@pytest.mark.parametrize("stream_hz", [0, 50])
def test_a_whole_machine_stop_is_not_charged_to_the_hosts_lease(stream_hz):
    """A VM's vCPUs can stop for seconds: then the board's clock (the simavr harness), the
    link process and the host all stop. The link must not count that time against the
    host's lease: the host, at normal priority, gets the CPU back later than the real-time
    link and harness, and a lease charged for the stop would run out before its next
    renewal. Here the link and the harness stop for 3.5 s, the host's renewals for 4.1 s,
    with a 3 s lease (charged for the stop it would run out mid-stop; not charged, the host
    has 2.4 s of margin for its normal-priority thread on a loaded machine). The
    link measures the stop on the board's clock (a probe heartbeat's t=), with telemetry
    streaming too (lines the board sends as it resumes must not be taken for the clock
    before the stop)."""
    import threading

    backend = _simavr(line="tcp")
    try:
        with LinkProcess(backend.port) as link:
            link.set_stream_hz(stream_hz)
            link.arm()
            link.set_pressure_kPa(10.0)
            paused, done = threading.Event(), threading.Event()

            def renew():
                while not done.is_set():
                    if not paused.is_set():
                        link.renew_lease(3.0)
                    time.sleep(0.1)

            th = threading.Thread(target=renew, daemon=True)
            th.start()
            time.sleep(0.5)
            paused.set()
            stop_for(3.5, link.pid, backend.proc.pid)
            time.sleep(0.6)  # the host comes back last
            paused.clear()
            time.sleep(0.5)
            status = link.status()
            done.set()
            th.join(2)
            assert status["state"] == "ARMED" and not status["fault_names"], status
            assert link.stats["lease_extended_s"] >= 3.0, link.stats
            link.vent()
    finally:
        backend.stop()


def test_the_emulator_process_answers_a_bad_control_line_with_err_and_runs_on():
    """Its control commands are the simavr harness's; a malformed one is one ERR line, as
    the harness gives, and changes nothing."""
    proc = subprocess.run(
        [sys.executable, "-m", "rig.link.emulator", "--serve"],
        input="A 0 abc\nA 0 nan\nA 5 1\nZ\nA 1 100\nQ\n",
        capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    lines = proc.stdout.splitlines()
    assert proc.returncode == 0, proc.stderr
    assert lines[0].startswith("LINE socket://127.0.0.1:")
    assert lines[1:5] == ["ERR unknown control command"] * 4
    assert lines[5].startswith("OK ")


def _armed_link_process_killed(board) -> LinkProcess:
    link = LinkProcess(board.port, reset_wait_s=3.0)  # its own open resets the board too
    link.arm()
    link.set_pressure_kPa(15.0)
    assert _until(lambda: board.pwm_duty() > 0.0, 5.0)
    os.kill(link.pid, signal.SIGKILL)
    return link


@pytest.mark.parametrize("kind", ["emulator", pytest.param("simavr", marks=pytest.mark.simavr)])
def test_a_killed_link_process_vents_a_board_that_resets_when_its_port_opens(kind):
    """A real Nano resets when its port is opened (DTR -> 100 nF -> RESET) and its
    bootloader swallows what comes next: the host's one vent byte was lost, the RC filter
    held the command, and the chamber stayed at pressure until the firmware booted, while
    the host believed it had vented. The host now keeps sending the vent byte (and ST)
    through the bootloader window until the board shows it: here the boot banner. (The
    emulator's model, and the simavr harness's --dtr-reset with the real firmware.)"""
    if kind == "simavr":
        _simavr().stop()  # skips without the toolchain; builds the firmware and harness
    board = start_backend(kind, line="tcp", dtr_reset_s=1.0)
    try:
        at_pressure = board.pwm_duty()
        link = _armed_link_process_killed(board)
        try:
            assert _until(lambda: not link.alive, 2.0)
            link.vent_now()  # straight to the port: returns once the board shows it
            assert board.pwm_duty() == 0.0  # (it returned at once, the command held)
            seen = _until(lambda: link.direct_vent, 8.0)
            t_seen = time.monotonic()
            assert seen and seen["outcome"] == "reset", seen
            assert "board reset and booted" in seen["detail"] and seen["seconds"] >= 0.9
            # when the host says so, the board has vented (and not before it reset)
            assert board.pwm_duty() == 0.0 and board.pwm_changed_at() <= t_seen
            assert board.bootloader_swallowed() > 0  # vent bytes went to the bootloader
            # the lost link's message says it too (once the receiver has it: a vent_now()
            # that came first is not repeated)
            assert _until(lambda: "the host vented" in str(link._dead), 6.0), link._dead
            with pytest.raises(LinkError, match=r"killed by signal 9\); the host vented .*reset"):
                link.status()
            if kind == "emulator":
                assert board.firmware_state()["state"] == "D"
        finally:
            link.close()
        assert at_pressure == 0.0  # (the first reading: before the arm)
    finally:
        board.stop()


def test_a_single_vent_byte_is_lost_in_the_bootloader_and_the_command_holds():
    """The old last resort, one vent byte on a fresh connection, against the model: the
    bootloader swallows it and, with nothing pulling D9 low, the command holds until the
    firmware boots; a 10 kOhm pull-down on D9 (firmware/README.md) lets it decay with
    tau = 46 ms instead."""
    import socket

    from rig.link.emulator import PULLDOWN_TAU_S
    from rig.link.protocol import encode_request

    for tau in (None, PULLDOWN_TAU_S):
        board = start_backend("emulator", line="tcp", dtr_reset_s=0.6, pulldown_tau_s=tau)
        try:
            host, port = board.port.removeprefix("socket://").split(":")
            with socket.create_connection((host, int(port))) as s:  # a host that dies armed
                s.settimeout(5.0)
                buf = b""
                while b"B dev=softbend" not in buf:  # after the bootloader's window
                    buf += s.recv(4096)
                for i, req in enumerate((("WD", 5000), ("ARM",), ("SET", "C", 60))):
                    s.sendall(encode_request(i + 1, *req))
                    time.sleep(0.05)
                assert _until(lambda b=board: b.pwm_duty() > 0.0, 2.0)
                time.sleep(0.1)
                duty = board.pwm_duty()
            with socket.create_connection((host, int(port))) as s:  # the port opens: reset
                t_open = time.monotonic()
                s.sendall(b"!")
                time.sleep(0.3)
                now_duty = board.pwm_duty()
                in_bootloader = time.monotonic() - t_open < 0.55
                assert board.bootloader_swallowed() >= 1
            if in_bootloader:  # (a starved test process may look too late: then no verdict)
                if tau is None:
                    assert now_duty == pytest.approx(duty), "held by the filter's caps"
                else:
                    assert now_duty < 0.01 * duty, "decayed through the pull-down"
            assert _until(lambda b=board: b.firmware_state()["state"] == "D", 2.0)
        finally:
            board.stop()
