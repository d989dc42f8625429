"""GSV-8 frames at byte level: commands, answers, measured values; good, torn and garbage."""

import struct
import threading
import time

import pytest

from rig.devices import DeviceError
from rig.devices import gsv8 as g

# A recorded conversation of a host starting a K3D120 on a GSV-8 (host -> device, device ->
# host), in the frame model of rig/devices/gsv8.py.
HOST_STOP = bytes.fromhex("AA 41 23 85")
HOST_SET_RATE_50 = bytes.fromhex("AA 45 8A 42 48 00 00 85")  # float32 50.0
HOST_GET_RATE = bytes.fromhex("AA 41 8B 85")
HOST_ZERO_ALL = bytes.fromhex("AA 42 0C FF 85")
HOST_START = bytes.fromhex("AA 41 24 85")
HOST_GET_VALUE = bytes.fromhex("AA 41 3B 85")
DEV_OK = bytes.fromhex("AA 41 00 85")
DEV_RATE_50 = bytes.fromhex("AA 45 00 42 48 00 00 85")
# measured values, int24, 3 channels: +1/8, -1/4 and +1/2 of full scale
DEV_VALUES_INT24 = bytes.fromhex("AA 0B 00 02 10 00 00 E0 00 00 40 00 00 85")


def test_command_bytes_are_exact():
    assert g.command(g.CMD_STOP) == HOST_STOP
    assert g.set_rate_command(50.0) == HOST_SET_RATE_50
    assert g.command(g.CMD_GET_RATE) == HOST_GET_RATE
    assert g.command(g.CMD_SET_ZERO, b"\xff") == HOST_ZERO_ALL
    assert g.command(g.CMD_START) == HOST_START
    assert g.command(g.CMD_GET_VALUE) == HOST_GET_VALUE


@pytest.mark.parametrize(
    ("dtype", "raw", "full_scale", "expected"),
    [
        (g.DTYPE_INT16, [16384, -32767], 50.0, [25.0008, -50.0]),
        (g.DTYPE_INT24, [4194304, -8388607], 50.0, [25.0, -50.0]),
        (g.DTYPE_FLOAT32, [1.25, -0.5], 50.0, [1.25, -0.5]),
    ],
)
def test_values_round_trip_each_type(dtype, raw, full_scale, expected):
    payload = g.encode_values(raw, dtype)
    vals = g.decode_values(payload)
    assert vals.dtype == dtype
    assert vals.scaled(full_scale) == pytest.approx(expected, abs=1e-3)


def test_recorded_values_frame_decodes_big_endian_int24():
    frames = g.FrameParser().feed(DEV_VALUES_INT24)
    assert len(frames) == 1 and frames[0].kind == g.TYPE_VALUES
    vals = g.decode_values(frames[0].payload)
    assert vals.raw == (0x100000, -0x200000, 0x400000)
    assert vals.scaled(8.0) == pytest.approx([1.0, -2.0, 4.0], abs=1e-5)


def test_int16_big_endian_bytes():
    payload = g.encode_values([0x0102, -2], g.DTYPE_INT16)
    assert payload == bytes.fromhex("0001 0102 FFFE")


def test_parser_byte_by_byte_and_torn_frames():
    p = g.FrameParser()
    out = []
    for b in DEV_VALUES_INT24[:-1]:
        out += p.feed(bytes([b]))
    assert out == []  # incomplete: nothing yet, nothing wrong
    out += p.feed(DEV_VALUES_INT24[-1:])
    assert len(out) == 1
    assert p.skipped_bytes == 0


def test_parser_skips_garbage_and_resyncs():
    p = g.FrameParser()
    junk = b"\x00\x13\xaa\xff\x85garbage\xaa"
    frames = p.feed(junk + DEV_OK + b"\x85\x85" + DEV_VALUES_INT24)
    kinds = [f.kind for f in frames]
    assert kinds == [g.TYPE_COMMAND, g.TYPE_VALUES]
    assert p.skipped_bytes >= len(junk)


def test_parser_rejects_wrong_end_byte_and_bad_status():
    p = g.FrameParser()
    bad_end = DEV_OK[:-1] + b"\x86"
    bad_status = bytes.fromhex("AA 05 00 00 01 02 03 85")  # value type 0: none
    assert p.feed(bad_end) == []
    assert p.feed(bad_status) == []
    assert p.skipped_bytes > 0
    assert p.feed(DEV_OK)[0].payload == b"\x00"


def test_decode_values_errors():
    with pytest.raises(g.FrameError):
        g.decode_values(b"\x00")
    with pytest.raises(g.FrameError):
        g.decode_values(b"\x00\x02\x01\x02")  # 2 bytes are not an int24
    with pytest.raises(g.FrameError):
        g.encode_frame(g.TYPE_VALUES, bytes(64))


class ScriptedPort:
    """Replays a recorded conversation: each expected host frame gets its recorded answer."""

    def __init__(self, script):
        self.script = list(script)
        self.written = bytearray()
        self.out = bytearray()
        self.cv = threading.Condition()
        self.mismatch = None

    def write(self, data):
        with self.cv:
            self.written += data
            expect, answer = self.script.pop(0) if self.script else (None, b"")
            if expect != data:
                self.mismatch = (expect, bytes(data))
            self.out += answer
            self.cv.notify_all()
        return len(data)

    def read(self, n=1):
        with self.cv:
            if not self.out:
                self.cv.wait(0.02)
            chunk = bytes(self.out[:n])
            del self.out[:n]
            return chunk

    def close(self):
        pass


def test_sensor_start_replays_recorded_conversation():
    port = ScriptedPort(
        [
            (HOST_STOP, DEV_OK),
            (HOST_SET_RATE_50, DEV_OK),
            (HOST_GET_RATE, DEV_RATE_50),
            (HOST_ZERO_ALL, DEV_OK),
            (HOST_START, DEV_OK + DEV_VALUES_INT24),
        ]
    )
    s = g.GSV8ForceSensor(port, axis=2, full_scale_N=8.0)
    s.start(rate_hz=50.0, zero=True)
    assert port.mismatch is None
    assert s.rate_hz == pytest.approx(50.0)
    deadline = time.monotonic() + 2
    while s.latest() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert s.latest()[1] == pytest.approx(4.0, abs=1e-5)
    assert s.describe()["axis"] == 2
    s._stop.set()


def test_sensor_error_answer_is_a_clear_device_error():
    port = ScriptedPort([(HOST_STOP, bytes.fromhex("AA 41 01 85"))])
    s = g.GSV8ForceSensor(port)
    with pytest.raises(DeviceError, match="error 0x01 \\(unknown command\\)"):
        s.request(g.CMD_STOP)
    s._stop.set()


def test_sensor_silent_device_times_out_in_one_line():
    port = ScriptedPort([(HOST_STOP, b"")])
    s = g.GSV8ForceSensor(port, answer_timeout_s=0.2)
    with pytest.raises(DeviceError, match="did not answer") as exc:
        s.request(g.CMD_STOP)
    assert "\n" not in str(exc.value)
    s._stop.set()


def test_get_value_answer_wrong_length_is_rejected():
    port = ScriptedPort([(HOST_GET_VALUE, bytes.fromhex("AA 44 00 00 02 01 85"))])
    s = g.GSV8ForceSensor(port)
    with pytest.raises(DeviceError, match="wrongly"):
        s.get_value()
    s._stop.set()


def test_sim_twin_streams_and_answers():
    force = [0.0, 0.0, 1.5]
    port = g.SimGSV8Port(lambda: tuple(force), full_scale_N=50.0)
    s = g.GSV8ForceSensor(port, axis=2, full_scale_N=50.0)
    s.start(rate_hz=100.0, zero=False)
    assert s.rate_hz == pytest.approx(100.0)
    time.sleep(0.2)
    assert s.latest()[1] == pytest.approx(1.5, abs=0.01)
    assert s.value_frames >= 5
    assert s.get_value()[2] == pytest.approx(1.5, abs=0.01)
    s.request(g.CMD_SET_ZERO, b"\xff")
    time.sleep(0.1)
    assert s.latest()[1] == pytest.approx(0.0, abs=0.01)
    # a rate the device refuses
    with pytest.raises(DeviceError, match="wrong parameter"):
        s.request(g.CMD_SET_RATE, struct.pack(">f", 1e6))
    s.close()


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200), st.integers(min_value=1, max_value=7))
def test_parser_never_crashes_and_hands_out_only_well_formed_frames(noise, chunk):
    p = g.FrameParser()
    data = noise + DEV_VALUES_INT24 + bytes(70)
    frames = []
    for i in range(0, len(data), chunk):
        frames += p.feed(data[i : i + chunk])
    for f in frames:
        assert f.kind in (g.TYPE_VALUES, g.TYPE_COMMAND)
        if f.kind == g.TYPE_VALUES:
            g.decode_values(f.payload)
    if g.START not in noise:  # noise without a start byte can never hide a good frame
        assert frames[-1].payload == DEV_VALUES_INT24[2:-1]
