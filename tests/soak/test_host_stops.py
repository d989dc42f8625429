"""Issue 20's soak of host stops (slow; in tests/soak/ so that pytest-xdist hands it out
first, beside the rest): short stops inside the lease ride through every time, and an 8 s
stop beside 4 CPU-bound processes is vented by the firmware within 3 s."""

import re

import pytest
from test_host_robustness import check_short_stops_ride_through, stopped_host_beside_load


@pytest.mark.simavr
@pytest.mark.slow
def test_a_stop_inside_the_lease_rides_through_every_time(tmp_path):
    """Issue 20: a 1.2 s stop once ended "device silent: valve link sent no telemetry for
    1.2 s" (the host's own stop blamed on the device). Six runs in a row: every one rides
    through (ages are judged on time the host ran)."""
    check_short_stops_ride_through(tmp_path, 6)


@pytest.mark.simavr
@pytest.mark.slow
@pytest.mark.parametrize("rt", [True, False], ids=["rt", "no-rt"])
def test_a_stopped_host_beside_load_is_vented_in_3_s_and_named(rt, tmp_path):
    """Issue 20: the run loop stopped 8 s beside 4 CPU-bound processes, the link at
    real-time priority and not: PWM 0 within 3 s of the stop every time (lease 2 s +
    watchdog 0.5 s), and the run, once continued, ends naming the vent and the stop."""
    res = stopped_host_beside_load(tmp_path, load=4, stop_s=8.0, rt=rt)
    assert res["pwm0_after_s"] is not None and res["pwm0_after_s"] <= 3.0, res
    assert res["status"] == "aborted", res
    assert re.fullmatch(
        r"firmware vented: host watchdog \(host stalled \d+\.\d s at t=[\d.]+ s\)", res["reason"]
    ), res
