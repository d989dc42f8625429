"""Calibrator line parsing: good, truncated and garbage lines; profiles; the reader."""

import re
import time

import pytest

from rig.devices import DeviceError
from rig.devices.calibrator import (
    PROFILES,
    CalibratorProfile,
    PressureCalibrator,
    SimCalibratorPort,
    check_profile_lines,
)

GEN = PROFILES["generic-ascii"]


@pytest.mark.parametrize(
    ("line", "kPa"),
    [
        (b"12.345 kPa\r\n", 12.345),
        (b"12.345\n", 12.345),
        (b"  0.0125 MPa\r\n", 12.5),
        (b"0.25bar\n", 25.0),
        (b"-0.05 kPa\n", -0.05),
        (b"1.5e1 kPa\n", 15.0),
    ],
)
def test_generic_profile_parses_good_lines(line, kPa):
    assert GEN.parse(line) == pytest.approx(kPa)


@pytest.mark.parametrize(
    "line",
    [
        b"",
        b"kPa\n",
        b"12.3.4 kPa\n",
        b"12.3 kPa extra\n",
        b"\xff\xfe\x00garbage\n",
        b"nan kPa\n",
        b"inf\n",
        b"ERR 17\n",
        b"12.3 furlongs\n",
        b"5000 kPa\n",  # outside the plausible window: garbage, not a reading
    ],
)
def test_generic_profile_rejects_garbage(line):
    assert GEN.parse(line) is None


class QuietPort:
    def readline(self):
        time.sleep(0.01)
        return b""

    def write(self, data):
        return len(data)

    def close(self):
        pass


def test_truncated_line_is_never_a_number():
    cal = PressureCalibrator(QuietPort())
    assert cal.feed_line(b"12.3") is None  # torn by a read timeout: might be 12.345
    assert cal.feed_line(b"12.345 kPa\n") == pytest.approx(12.345)
    assert cal.stats.lines_bad == 1 and cal.stats.lines_ok == 1
    assert cal.latest().pressure_kPa == pytest.approx(12.345)
    cal.close()


def test_configurable_regex_and_unit():
    p = CalibratorProfile.from_dict(
        {"name": "boost", "regex": r"^P:(?P<value>[-0-9.]+);.*$", "unit": "MPa", "port": "x"}
    )
    assert p.parse(b"P:0.0200;OK\r\n") == pytest.approx(20.0)
    assert p.parse(b"Q:0.0200;OK\r\n") is None


def test_bad_profiles_are_refused():
    with pytest.raises(ValueError, match="value"):
        CalibratorProfile(regex=r"(?P<x>\d+)")
    with pytest.raises(ValueError, match="bad regex"):
        CalibratorProfile(regex=r"(")
    with pytest.raises(ValueError, match="unit"):
        CalibratorProfile(unit="furlong")
    with pytest.raises(ValueError, match="unknown calibrator settings"):
        CalibratorProfile.from_dict({"colour": "red"})


def test_reader_counts_bad_lines_and_keeps_good_ones():
    port = SimCalibratorPort(lambda: 10.0, rate_hz=200.0, noise_kPa=0.0)
    bad = []
    cal = PressureCalibrator(port, on_bad_line=bad.append)
    time.sleep(0.2)
    port.garbage = 1.0
    n_ok = cal.stats.lines_ok
    time.sleep(0.2)
    cal.close()
    assert n_ok > 5
    assert cal.stats.lines_bad > 5 and len(bad) == cal.stats.lines_bad
    assert all(v == pytest.approx(10.0) for v in cal.window(10.0))


def test_polled_profile_sends_its_poll_command():
    port = SimCalibratorPort(lambda: 3.0, fmt="P={:.3f} kPa", poll_reply=True, noise_kPa=0.0)
    sent = []
    orig = port.write

    def write(data):
        sent.append(data)
        return orig(data)

    port.write = write
    cal = PressureCalibrator(port, PROFILES["generic-polled"])
    time.sleep(0.5)
    cal.close()
    assert sent and all(s == b"READ?\r\n" for s in sent)
    assert cal.latest().pressure_kPa == pytest.approx(3.0)


def test_a_device_that_answers_wrongly_is_one_clear_line():
    with pytest.raises(DeviceError, match="answers wrongly") as exc:
        check_profile_lines(GEN, [b"HELLO\r\n", b"\x00\x01"])
    assert "\n" not in str(exc.value)
    check_profile_lines(GEN, [b"junk\n", b"1.0 kPa\n"])


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=40))
def test_parse_random_bytes_is_a_number_only_if_the_line_says_it(line):
    value = GEN.parse(line + b"\n")
    if value is not None:
        text = line.decode("ascii").strip()
        number = re.match(r"[-+0-9.eE]+", text).group(0)
        assert float(number) != 0 or value == 0
        assert GEN.min_kPa <= value <= GEN.max_kPa
        assert any(c.isdigit() for c in text)
