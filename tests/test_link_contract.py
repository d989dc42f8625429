"""The contract suite: one set of tests run against the Python emulator and against the real
firmware ELF in simavr (paced to the wall clock), both driven through ValveLink. Each board
runs in a process of its own on a loopback TCP line, one host at a time (the emulator on a
pty inside the pytest worker once answered a CAL 500 ms late under load)."""

from __future__ import annotations

import random
import time

import pytest
from _firmware_helpers import BACKENDS, started_backend, wait_for

from rig.link import hardware as hw
from rig.link.link import DeviceError, LinkError, ValveLink
from rig.link.protocol import crc16_fast, encode_request, frame


@pytest.fixture(scope="module", params=BACKENDS)
def backend(request):
    yield from started_backend(request.param, line="tcp")


@pytest.fixture
def link(backend):
    backend.set_analog_mV(0, hw.MON_ZERO_MV)
    backend.set_analog_mV(1, 0)
    lk = ValveLink(backend.port)
    lk.write_raw(b"\n")  # end any partial line a previous test left
    time.sleep(0.01)
    lk.request("STREAM", 0)
    lk.vent()
    try:
        lk.clear_fault()
    except DeviceError:
        pass
    lk.request("LIM", "30.0", "36.0", 1000)
    lk.set_watchdog_ms(500)
    yield lk
    lk.close()


def test_boots_vented_and_disarmed(backend, link):
    # the first test on a fresh back end sees the state right after boot
    st = link.status()
    assert st["state"] == "DISARMED"
    assert st["faults"] == 0
    assert st["command_counts"] == 0
    assert backend.pwm_duty() == 0.0
    assert st["reset_cause"] == "POR"
    assert st["calibration_source"] == "default"  # erased EEPROM fails its CRC: defaults


def test_identify(link, backend):
    ident = link.identify
    assert ident["device"] == "softbend"
    assert ident["protocol_version"] == 1
    assert ident["firmware_version"].startswith("0.1.0")
    assert len(ident["build_id"]) == 8
    assert ident["pwm_top"] == hw.PWM_TOP
    assert ident["limits"]["max_kPa"] == 30.0
    assert ident["limits"]["trip_kPa"] == 36.0
    assert ident["limits"]["max_counts"] == hw.MAX_C_CAP == 136  # nominal, floor
    assert ident["watchdog_ms"] == 500
    assert ident["reset_cause"] in ("POR", "WDT", "NONE", "EXT", "POR+EXT")
    assert ident["calibration_source"] in ("default", "eeprom")


def test_arm_set_and_pwm_follows(link, backend):
    link.arm()
    assert link.status()["state"] == "ARMED"
    assert link.set_counts(100) == 100
    assert wait_for(lambda: backend.pwm_duty() >= 100 / 4096 - 1e-9, 1.0)
    assert backend.pwm_duty() == pytest.approx(100 / 4096, abs=1e-6)
    target = link.set_pressure_kPa(12.5)
    assert target == hw.kPa_to_counts(12.5)
    assert wait_for(lambda: abs(backend.pwm_duty() - target / 4096) < 1e-6, 1.0)
    st = link.status()
    assert st["command_counts"] == target and st["target_counts"] == target
    link.disarm()
    assert backend.pwm_duty() == 0.0
    assert link.status()["state"] == "DISARMED"


def test_vent_command(link, backend):
    link.arm()
    link.set_counts(60)
    assert wait_for(lambda: backend.pwm_duty() > 0)
    link.vent()
    assert backend.pwm_duty() == 0.0
    assert link.status()["state"] == "DISARMED"


def test_monitor_and_a1_readings(link, backend):
    backend.set_analog_mV(0, hw.kPa_to_monitor_mV(20.0))
    backend.set_analog_mV(1, 2500)
    time.sleep(0.02)
    st = wait_for(lambda: (s := link.status())["a1_counts"] > 500 and s, 1.0)
    assert st["monitor_counts"] == hw.mV_to_adc(hw.kPa_to_monitor_mV(20.0))
    assert st["monitor_kPa"] == pytest.approx(20.0, abs=1.2)  # one ADC count is 1.1 kPa
    assert st["a1_counts"] == hw.mV_to_adc(2500)


def test_error_replies(link):
    cases = [
        (("FOO",), 4),
        (("SET", "X", 1), 5),
        (("SET", "C"), 5),
        (("SET", "P", "1.25"), 5),
        (("WD", 99), 5),
        (("WD", 5001), 5),
        (("STREAM", 501), 5),
        (("LIM", "30.1", "36.0", 100), 5),
        (("CAL", 1, 2, 3), 5),
        (("ID", 1), 5),
        (("SET", "C", 10), 6),  # not armed
    ]
    for args, code in cases:
        with pytest.raises(DeviceError) as exc:
            link.request(*args)
        assert exc.value.code == code, args
    assert link.status()["errors"]["unknown"] >= 1


def test_bad_frames_are_answered_counted_and_never_acted_on(link, backend):
    before = link.status()["errors"]
    r = link.transact_raw(b"9 ARM*0000\n", seq=9)
    assert r is not None and not r.ok and r.code == 1 and r.seq == 9
    r = link.transact_raw(b"10 ARM\n", seq=10)
    assert r is not None and r.code == 2 and r.seq == 10
    r = link.transact_raw(b"11 " + b"A" * 100 + b"\n", seq=11)
    assert r is not None and r.code == 3
    r = link.transact_raw(b"12 A\x07RM*1234\n", seq=12)
    assert r is not None and r.code == 2
    r = link.transact_raw(frame("65536 ARM"), seq=None)
    assert r is not None and r.code == 2 and r.seq is None
    r = link.transact_raw(frame("x ARM"), seq=None)
    assert r is not None and r.code == 2 and r.seq is None
    st = link.status()
    assert st["state"] == "DISARMED" and backend.pwm_duty() == 0.0
    assert st["errors"]["crc"] == before["crc"] + 1
    assert st["errors"]["syntax"] == before["syntax"] + 4
    assert st["errors"]["overflow"] == before["overflow"] + 1


def test_sequence_numbers_are_echoed(link):
    for seq in (0, 1, 4242, 65535):
        r = link.transact_raw(encode_request(seq, "HB"), seq=seq)
        assert r is not None and r.ok and r.seq == seq
    body = b"7 HB"
    lower = body + b"*%04x\n" % crc16_fast(body)
    r = link.transact_raw(lower, seq=7)
    assert r is not None and r.ok  # lower-case hex is accepted
    assert link.transact_raw(b"\r\n\n", seq=None, timeout_s=0.1) is None  # empty: no reply


def test_link_retries_once_after_crc_error(link):
    real = link._encode
    calls = []

    def corrupt_first(seq, cmd, *args):
        data = real(seq, cmd, *args)
        calls.append(cmd)
        if len(calls) == 1:
            data = data[:-3] + (b"00" if data[-3:-1] != b"00" else b"11") + b"\n"
        return data

    link._encode = corrupt_first
    try:
        assert link.status()["state"] == "DISARMED"
    finally:
        link._encode = real
    assert calls == ["ST", "ST"]
    assert link.stats["retries"] == 1


def test_max_command_vents_and_latches(link, backend):
    link.arm()
    link.set_counts(50)
    assert wait_for(lambda: backend.pwm_duty() > 0)
    max_c = link.identify["limits"]["max_counts"]
    with pytest.raises(DeviceError) as exc:
        link.set_counts(max_c + 1)
    assert exc.value.code == 7
    assert backend.pwm_duty() == 0.0
    st = link.status()
    assert st["state"] == "FAULT" and "max-command" in st["fault_names"]
    with pytest.raises(DeviceError) as exc:
        link.arm()
    assert exc.value.code == 6
    time.sleep(0.3)
    link.heartbeat()
    assert link.status()["state"] == "FAULT"  # latched: time and traffic do not clear it
    link.clear_fault()
    assert link.status()["state"] == "DISARMED"
    link.arm()
    assert link.set_counts(max_c) == max_c
    with pytest.raises(DeviceError) as exc:
        link.request("SET", "P", "30.1")
    assert exc.value.code == 7


def test_limits_can_only_be_lowered(link):
    lim = link.set_limits(20.0, 25.0, 2000)
    assert lim == {
        "max_kPa": 20.0,
        "trip_kPa": 25.0,
        "slew_counts_per_s": 2000,
        "max_counts": hw.nominal_max_counts(200),
    }
    assert link.limits() == lim
    link.arm()
    with pytest.raises(DeviceError) as exc:
        link.set_counts(lim["max_counts"] + 1)
    assert exc.value.code == 7
    link.clear_fault()
    with pytest.raises(DeviceError):
        link.set_limits(30.1, 36.0, 1000)
    with pytest.raises(DeviceError):
        link.set_limits(30.0, 36.1, 1000)


def test_overpressure_trip_latches(link, backend):
    link.arm()
    link.set_counts(80)
    assert wait_for(lambda: backend.pwm_duty() > 0)
    backend.set_analog_mV(0, hw.kPa_to_monitor_mV(45.0))
    assert wait_for(lambda: backend.pwm_duty() == 0.0, 0.2)
    st = link.status()
    assert st["state"] == "FAULT" and "overpressure" in st["fault_names"]
    with pytest.raises(DeviceError) as exc:
        link.clear_fault()  # refused while the monitor still reads high
    assert exc.value.code == 6
    backend.set_analog_mV(0, hw.MON_ZERO_MV)
    time.sleep(0.02)
    link.clear_fault()
    # in any state, also when disarmed
    backend.set_analog_mV(0, hw.kPa_to_monitor_mV(45.0))
    assert wait_for(lambda: link.status()["state"] == "FAULT", 0.5)
    backend.set_analog_mV(0, hw.MON_ZERO_MV)


def test_monitor_lost_while_armed_vents_and_latches(link, backend):
    backend.set_analog_mV(0, 0)  # monitor wire off: disarmed, that is not a fault
    time.sleep(0.02)
    assert link.status()["state"] == "DISARMED"
    backend.set_analog_mV(0, hw.MON_ZERO_MV)
    time.sleep(0.02)
    link.arm()
    link.set_counts(60)
    assert wait_for(lambda: backend.pwm_duty() > 0)
    backend.set_analog_mV(0, 300)  # 0.3 V: no live ITV2050 reads that
    assert wait_for(lambda: backend.pwm_duty() == 0.0, 0.2)
    st = link.status()
    assert st["state"] == "FAULT" and st["fault_names"] == ["monitor-lost"]
    backend.set_analog_mV(0, hw.MON_ZERO_MV)
    link.clear_fault()


def test_realtime_vent_byte_mid_frame(link, backend):
    link.arm()
    link.set_counts(100)
    assert wait_for(lambda: backend.pwm_duty() > 0)
    rtv = link.status()["errors"]["rt_vents"]
    link.write_raw(b"77 SE")  # half a frame...
    link.write_raw(b"!")  # ...the vent byte acts at once
    assert wait_for(lambda: backend.pwm_duty() == 0.0, 0.2)
    tail = b"T C 50*%04X\n" % crc16_fast(b"77 SET C 50")
    link.write_raw(tail)  # the rest of the interrupted frame is never acted on
    time.sleep(0.1)
    st = link.status()
    assert st["state"] == "DISARMED"
    assert st["errors"]["rt_vents"] == rtv + 1
    assert backend.pwm_duty() == 0.0


def test_slew_limit_in_mcu_time(link, backend):
    frames = []
    link.add_telemetry_listener(frames.append)
    link.set_stream_hz(200)
    link.arm()
    link.set_counts(120)  # 1000 counts/s -> 120 ms ramp
    assert wait_for(lambda: frames and frames[-1].command_counts == 120, 1.0)
    link.set_stream_hz(0)
    ramp = [f for f in frames if f.state == "ARMED"]
    assert len(ramp) >= 10
    for a, b in zip(ramp, ramp[1:]):
        dt = b.t_mcu_ms - a.t_mcu_ms
        assert 0 <= b.command_counts - a.command_counts <= dt * 1.0 + 1
    assert any(0 < f.command_counts < 120 for f in ramp)  # it did ramp


def test_telemetry_stream(link, backend):
    frames = []
    link.add_telemetry_listener(frames.append)
    assert link.set_stream_hz(100) == 100
    wait_for(lambda: len(frames) >= 30, 2.0)
    assert link.set_stream_hz(0) == 0
    time.sleep(0.05)
    n = len(frames)
    time.sleep(0.1)
    assert len(frames) == n  # stopped
    assert n >= 30
    seqs = [f.seq for f in frames]
    assert all((b - a) & 0xFFFF == 1 for a, b in zip(seqs, seqs[1:]))
    dts = [b.t_mcu_ms - a.t_mcu_ms for a, b in zip(frames, frames[1:])]
    assert all(dt == 10 for dt in dts)  # 100 Hz in MCU time, exactly
    f = frames[-1]
    assert f.state == "DISARMED" and f.faults == 0 and f.command_counts == 0
    assert f.monitor_counts == hw.mV_to_adc(hw.MON_ZERO_MV)
    assert link.latest_telemetry is f


def test_telemetry_beyond_the_line_rate_is_dropped_and_counted(link):
    # 500 Hz x ~40 bytes is more than 115200 baud carries: the device skips slots whose
    # line would not fit its TX ring, counts them, and the host sees the same gaps. Exact
    # under any load: STREAM 0 reports the next slot's TSEQ, so the slots skipped after
    # the last line that arrived are known too (load only moves drops between the two)
    frames = []
    corrupt0 = link.stats["frames_corrupt"]
    drop0 = link.status()["errors"]["telemetry_dropped"]
    link.add_telemetry_listener(frames.append)
    link.set_stream_hz(500)
    time.sleep(0.5)
    # a saturated line (the test's own doing) may hold the reply behind a full TX ring
    tseq = int(link.request("STREAM", 0, timeout_s=3.0).fields["tseq"])
    time.sleep(0.05)
    link.remove_telemetry_listener(frames.append)
    dropped = link.status()["errors"]["telemetry_dropped"] - drop0
    seqs = [f.seq for f in frames]
    gaps = sum((b - a - 1) & 0xFFFF for a, b in zip(seqs, seqs[1:]))
    tail = (tseq - seqs[-1] - 1) & 0xFFFF
    info = f"dropped {dropped}, gaps {gaps}, after the last frame {tail}, frames {len(frames)}"
    assert dropped > 0 and gaps > 0, info
    assert gaps + tail == dropped, info
    assert link.stats["frames_corrupt"] == corrupt0


def _slip_s(backend) -> float:
    """Simulated time the simavr harness gave up because the machine could not keep pace."""
    return backend.sim_time()["slip_s"] if hasattr(backend, "sim_time") else 0.0


def test_host_watchdog_vents_on_time(link, backend):
    """Vents no earlier than the timeout and within 100 ms after it (wall clock), and in
    MCU time strictly after it. Pacing never runs the simulation faster than the wall
    clock, so the lower bound holds always; when a starved machine (here: VMs with heavy
    CPU steal) made the simulation slip behind, the slipped time is not the firmware's
    and is allowed on top of the upper bound."""
    for timeout_ms in (500, 200):
        link.set_watchdog_ms(timeout_ms)
        frames = []
        link.add_telemetry_listener(frames.append)
        link.set_stream_hz(200)
        link.arm()
        link.set_counts(100)
        assert wait_for(lambda: backend.pwm_duty() > 0)
        link.pause_heartbeat()
        slip0 = _slip_s(backend)
        t_sent = time.monotonic()
        t_hb_mcu = link.heartbeat()
        t_reply = time.monotonic()
        while backend.pwm_duty() > 0 and time.monotonic() - t_sent < 2.0:
            time.sleep(0.001)
        # the back end stamps the moment the duty changed (immune to this process's
        # scheduling); the polling time is only an upper bound on it
        t_off = backend.pwm_changed_at()
        assert t_off <= time.monotonic()
        slipped = _slip_s(backend) - slip0
        link.pause_heartbeat(False)
        wait_for(lambda fr=frames: fr and fr[-1].state == "FAULT", 0.5)
        link.set_stream_hz(0)
        link.remove_telemetry_listener(frames.append)
        assert t_off - t_sent >= timeout_ms / 1000
        assert t_off - t_reply <= timeout_ms / 1000 + 0.100 + slipped, f"slipped {slipped} s"
        first_fault = next(f for f in frames if f.state == "FAULT")
        last_armed = [f for f in frames if f.state == "ARMED"][-1]
        assert last_armed.t_mcu_ms - t_hb_mcu <= timeout_ms
        # the reply's t= is when it was formatted, up to a tick after the frame fed the
        # watchdog (which trips strictly after timeout_ms of the feed): >= against the reply
        assert timeout_ms <= first_fault.t_mcu_ms - t_hb_mcu <= timeout_ms + 100
        st = link.status()
        assert st["state"] == "FAULT" and st["fault_names"] == ["host-watchdog"]
        link.clear_fault()


def test_heartbeats_keep_it_armed(link, backend):
    link.set_watchdog_ms(400)  # the link then heartbeats every 100 ms
    link.arm()
    link.set_counts(40)
    time.sleep(1.0)  # the link's heartbeat thread feeds the watchdog
    assert link.status()["state"] == "ARMED"
    assert backend.pwm_duty() > 0


def test_calibration_roundtrip_and_hardware_watchdog_reset(link, backend):
    cal = {"cz": 15, "cs": 4600, "mz": 2060, "ms": 905}
    got = link.write_calibration(cal)
    assert got == {**cal, "source": "eeprom"}
    assert link.read_calibration() == got
    link.arm()
    assert link.set_pressure_kPa(10.0) == hw.kPa_to_counts(10.0, cal)
    with pytest.raises(DeviceError) as exc:
        link.write_calibration(cal)  # not while armed
    assert exc.value.code == 6
    assert wait_for(lambda: backend.pwm_duty() > 0)
    ident = link.selftest_hardware_watchdog()  # the AVR watchdog resets the MCU
    assert "WDT" in ident["reset_cause"]
    assert link.last_boot["reset"] == ident["reset_cause"]
    st = link.status()
    assert st["state"] == "DISARMED" and backend.pwm_duty() == 0.0
    assert link.read_calibration() == got  # EEPROM survives the reset, CRC checked
    assert ident["calibration_source"] == "eeprom"
    default = link.write_calibration(hw.CAL_DEFAULT)
    assert {k: default[k] for k in hw.CAL_DEFAULT} == hw.CAL_DEFAULT


def _fuzz_bytes(rng: random.Random, n_bytes: int) -> bytes:
    out = bytearray()
    while len(out) < n_bytes:
        k = rng.random()
        if k < 0.35:
            out += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        elif k < 0.5:
            out += b"\n"
        elif k < 0.65:  # well-formed but wrong CRC (even ARM: never acted on)
            body = f"{rng.randrange(70000)} {rng.choice(['ARM', 'SET C 100', 'CLR', 'ST'])}"
            out += body.encode() + b"*%04X\n" % ((crc16_fast(body.encode()) + 1) & 0xFFFF)
        elif k < 0.8:  # valid CRC, unknown command or bad argument (never ARM)
            body = rng.choice(["ZAP", "SET Q 1", "WD 7", "STREAM 999", "LIM a b c", "SET C 5"])
            out += frame(f"{rng.randrange(65536)} {body}")
        elif k < 0.9:  # overlong line
            out += b"1 " + bytes(rng.choice(b"ABC 0123*") for _ in range(rng.randrange(64, 300)))
            out += b"\n"
        else:  # truncated frames, stray CR, NUL, vent bytes
            out += rng.choice([b"5 AR", b"\r", b"\x00", b"!", b"*", b"12 ST*", b"\x01\xff"])
    return bytes(out[:n_bytes])


@pytest.mark.slow
def test_fuzz_100kB(link, backend):
    rng = random.Random(20261213)
    data = _fuzz_bytes(rng, 100_000)
    assert len(data) >= 100_000
    link.pause_heartbeat()
    link._serial.write_timeout = 20  # a pty takes ~16 kB at once, then drains at line rate
    for i in range(0, len(data), 512):
        link.write_raw(data[i : i + 512])
    link.write_raw(b"\n")
    # let the replies to the garbage drain: wait until nothing arrives for 0.2 s
    deadline = time.monotonic() + 30
    last = -1
    while link.stats["bytes_rx"] != last and time.monotonic() < deadline:
        last = link.stats["bytes_rx"]
        time.sleep(0.2)
    # on a loaded machine the device may still be answering garbage lines (their "R -"
    # replies match any request): resync on a heartbeat answered with its own seq
    seq = 60000
    while time.monotonic() < deadline:
        seq += 1
        r = link.transact_raw(encode_request(seq, "HB"), seq=seq, timeout_s=0.5)
        if r is not None and r.ok and r.seq == seq:
            break
    link.pause_heartbeat(False)
    # A loaded machine drains the backlog more slowly than the 0.2 s quiet gap above
    # assumes (seen under `make test-load`): ask until the device answers, for at most 10 s;
    # what this test checks is that it still answers correctly, not how soon.
    deadline = time.monotonic() + 10
    while True:
        try:
            st = link.status()
            break
        except LinkError:
            if time.monotonic() > deadline:
                raise
    assert st["state"] != "ARMED"
    assert backend.pwm_duty() == 0.0
    errs = st["errors"]
    assert errs["crc"] > 20 and errs["syntax"] > 20 and errs["unknown"] > 20
    assert errs["overflow"] > 5
    # still answers correctly: identify, then a full arm/set/vent cycle
    assert link.request("ID").fields["dev"] == "softbend"
    try:
        link.clear_fault()
    except DeviceError:
        pass
    link.arm()
    link.set_counts(30)
    assert wait_for(lambda: backend.pwm_duty() > 0, 1.0)
    link.vent()
    assert backend.pwm_duty() == 0.0


# ---- issue 11: limits in raw counts, calibration bounds, flow control, fresh-line banner ----


def test_limits_do_not_depend_on_the_calibration(link, backend):
    """A calibration at the edge of the bounds changes SET P's count, never the cap or the
    trip; a calibration outside the bounds is ERR 5 and changes nothing."""
    before = link.read_calibration()
    for bad in ((40960, 1, 10240, 65535), (0, 45510, 2048, 9100), (201, 4551, 2048, 910)):
        with pytest.raises(DeviceError) as exc:
            link.write_calibration(dict(zip(("cz", "cs", "mz", "ms"), bad)))
        assert exc.value.code == 5
        assert link.read_calibration() == before
    weak = {"cz": 200, "cs": 4733, "mz": 2108, "ms": 974}  # the corner asking most counts
    link.write_calibration(weak)
    try:
        link.arm()
        max_c = link.identify["limits"]["max_counts"]
        assert max_c == 136  # floor(30 * 4096 / 900): nominal, whatever the calibration
        assert link.set_pressure_kPa(30.0) == max_c  # the calibration asks 162: capped
        assert link.set_pressure_kPa(10.0) == hw.kPa_to_counts(10.0, weak)
        with pytest.raises(DeviceError) as exc:
            link.request("SET", "P", "30.1")
        assert exc.value.code == 7
        link.clear_fault()
        # the nominal 36 kPa monitor voltage trips although this calibration reads it lower
        backend.set_analog_mV(0, hw.kPa_to_monitor_mV(36.0))
        st = wait_for(lambda: (s := link.status())["state"] == "FAULT" and s, 0.5)
        assert st and "overpressure" in st["fault_names"]
        assert st["monitor_kPa"] < 36.0
        backend.set_analog_mV(0, hw.MON_ZERO_MV)
        time.sleep(0.02)
        link.clear_fault()
    finally:
        link.write_calibration(hw.CAL_DEFAULT)


def _raw_port(backend):
    """A plain pyserial port on the board's line (the link closed first: one host at a time)."""
    from rig.link.link import open_port

    s = open_port(backend.port, 115200, timeout=0.05)
    s.reset_input_buffer()
    return s


def _read_lines(s, idle_s: float = 0.3, limit_s: float = 10.0) -> list[bytes]:
    """Read until nothing arrives for idle_s; the complete lines."""
    buf = bytearray()
    t_last = time.monotonic()
    t_end = t_last + limit_s
    while time.monotonic() - t_last < idle_s and time.monotonic() < t_end:
        data = s.read(4096)
        if data:
            buf += data
            t_last = time.monotonic()
    return bytes(buf).split(b"\n")[:-1]


def test_pipelined_requests_get_exactly_one_reply_each(link, backend):
    """20 ID frames in one write (more than the window): each answered once, in order,
    with its reply or ERR 9 busy; within the window (16 HB) every one in full."""
    link.close()
    s = _raw_port(backend)
    try:
        s.write(b"\n")
        _read_lines(s, 0.1)
        s.write(b"".join(frame(f"{i} ID") for i in range(100, 120)))
        lines = [ln for ln in _read_lines(s) if ln.startswith(b"R ")]
        seqs = [int(ln.split()[1]) for ln in lines]
        assert seqs == list(range(100, 120)), lines
        assert all(b" OK dev=softbend " in ln or b" ERR 9 busy*" in ln for ln in lines)
        s.write(b"".join(frame(f"{i} HB") for i in range(200, 216)))
        lines = [ln for ln in _read_lines(s) if ln.startswith(b"R ")]
        assert [int(ln.split()[1]) for ln in lines] == list(range(200, 216))
        assert all(b" OK t=" in ln for ln in lines)
    finally:
        s.close()


def test_an_overlong_line_is_answered_once_and_the_next_is_intact(link, backend):
    # (a receive-ring overrun, which needs the main loop stalled, is in the host unit tests)
    link.close()
    s = _raw_port(backend)
    try:
        s.write(b"\n")
        _read_lines(s, 0.1)
        s.write(b"7 " + b"A" * 5000 + b"\n" + frame("8 HB"))
        lines = [ln for ln in _read_lines(s, idle_s=1.0) if ln.startswith(b"R ")]
        assert len(lines) == 2, lines
        assert b"ERR 3 overflow" in lines[0]
        assert lines[1].startswith(b"R 8 OK t=")
    finally:
        s.close()


def test_boot_banner_starts_on_a_fresh_line(link, backend):
    link.close()
    s = _raw_port(backend)
    try:
        s.write(frame("5 STREAM 200"))
        time.sleep(0.2)
        s.write(frame("6 WDT"))
        data = b"\n".join(_read_lines(s, 0.5)) + b"\n"
        i = data.find(b"B dev=softbend ")
        assert i > 0 and data[i - 1 : i] == b"\n", data[-300:]
        assert b"reset=WDT" in data[i:]
    finally:
        s.close()
    lk = ValveLink(backend.port)
    try:
        lk.request("STREAM", 0)
    finally:
        lk.close()


def test_host_parses_a_banner_glued_to_a_torn_line():
    """An older firmware (or a reset with bytes lost) can glue the banner to the line the
    reset cut short; the host still sees the boot (a fake device on a raw pty)."""
    import os
    import threading
    import tty

    from rig.link.protocol import parse_line

    master, slave = os.openpty()
    tty.setraw(slave)
    port = os.ttyname(slave)
    stop = threading.Event()

    def device():
        buf = b""
        while not stop.is_set():
            try:
                buf += os.read(master, 256)
            except OSError:
                return
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                seq = line.split(b" ")[0].decode()
                body = (
                    f"R {seq} OK dev=softbend fw=0.1.0 proto=1 build=00000000 reset=POR "
                    "top=4095 max_c=136 max_kPa=30.0 trip_kPa=36.0 slew=1000 wd_ms=500 cal=default"
                    if b" ID*" in line
                    else f"R {seq} OK"
                )
                os.write(master, frame(body).replace(b"\r", b""))

    t = threading.Thread(target=device, daemon=True)
    t.start()
    lk = ValveLink(port, heartbeat_s=None)
    try:
        banner = frame("B dev=softbend fw=0.1.0 proto=1 reset=WDT")
        assert parse_line(banner.rstrip(b"\n")).fields["reset"] == "WDT"
        os.write(master, b"T 3759 187143 0 204 -0." + banner)
        assert wait_for(lambda: lk.stats["boots_seen"] == 1, 2.0)
        assert lk.last_boot["reset"] == "WDT"
    finally:
        stop.set()
        lk.close()
        os.close(master)
        os.close(slave)


def test_an_eeprom_record_outside_the_bounds_is_not_used_at_boot():
    """(emulator: simavr starts with an erased EEPROM; the firmware side is in test_host.c)"""
    from rig.link.backend import start_backend

    emu = start_backend("emulator", line="tcp")
    try:
        emu.write_eeprom_record({"cz": 0, "cs": 45510, "mz": 2048, "ms": 9100})
        with ValveLink(emu.port) as lk:
            ident = lk.selftest_hardware_watchdog()  # reboots: the record is read again
            assert ident["calibration_source"] == "rejected"
            assert lk.read_calibration() == {**hw.CAL_DEFAULT, "source": "rejected"}
            assert lk.identify["limits"]["max_counts"] == hw.MAX_C_CAP
    finally:
        emu.stop()
