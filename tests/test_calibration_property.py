"""Property test (issue 11): for every calibration the firmware accepts and every SET, the
PWM count never exceeds the nominal 30 kPa count, and a monitor voltage at or above the
nominal 36 kPa level trips; every calibration outside the bounds is refused and changes
nothing. On both back ends (the exhaustive grid is in the host unit tests, test_host.c)."""

from __future__ import annotations

import time

import pytest
from _firmware_helpers import BACKENDS, started_backend, wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rig.link import hardware as hw
from rig.link.link import DeviceError, ValveLink

KEYS = ("cz", "cs", "mz", "ms")
inside = st.fixed_dictionaries({k: st.integers(*hw.CAL_BOUNDS[k]) for k in KEYS})


@st.composite
def outside(draw):
    cal = draw(inside)
    key = draw(st.sampled_from(KEYS))
    lo, hi = hw.CAL_BOUNDS[key]
    below = list(range(max(0, lo - 500), lo))
    cal[key] = draw(
        st.sampled_from(below + list(range(hi + 1, hi + 500)))
        if below
        else st.integers(hi + 1, 99999)
    )
    return cal


@pytest.fixture(scope="module", params=BACKENDS)
def link(request):
    for b in started_backend(request.param):
        lk = ValveLink(b.port)
        lk.backend = b
        yield lk
        lk.write_calibration(hw.CAL_DEFAULT)
        lk.close()


SLOW_IO = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


@SLOW_IO
@given(cal=inside, kPa=st.lists(st.integers(0, 300), min_size=3, max_size=6))
def test_no_accepted_calibration_lifts_the_cap(link, cal, kPa):
    link.vent()
    assert link.write_calibration(cal) == {**cal, "source": "eeprom"}
    link.arm()
    for dk in [300, *kPa]:  # 30.0 kPa always, then some
        target = link.set_pressure_kPa(dk / 10)
        assert target <= hw.MAX_C_CAP
        assert target == min(hw.MAX_C_CAP, hw.kPa_to_counts(dk / 10, cal))
    with pytest.raises(DeviceError) as exc:
        link.request("SET", "C", hw.MAX_C_CAP + 1)
    assert exc.value.code == 7
    link.clear_fault()


@SLOW_IO
@given(cal=inside, mV=st.floats(hw.kPa_to_monitor_mV(36.0), 5000.0))
def test_a_monitor_at_or_above_nominal_36_kPa_trips_whatever_the_calibration(link, cal, mV):
    b = link.backend
    link.vent()
    link.write_calibration(cal)
    link.arm()
    b.set_analog_mV(0, mV)
    st_ = wait_for(lambda: (s := link.status())["state"] == "FAULT" and s, 0.5)
    assert st_ and "overpressure" in st_["fault_names"], (cal, mV)
    b.set_analog_mV(0, hw.MON_ZERO_MV)
    time.sleep(0.01)
    assert wait_for(lambda: _clear(link), 0.5)


def _clear(link) -> bool:
    try:
        link.clear_fault()
        return True
    except DeviceError:
        return False


@SLOW_IO
@given(cal=outside())
def test_a_calibration_outside_the_bounds_is_refused_and_changes_nothing(link, cal):
    link.vent()
    before = link.read_calibration()
    with pytest.raises(DeviceError) as exc:
        link.write_calibration(cal)
    assert exc.value.code == 5
    assert link.read_calibration() == before
