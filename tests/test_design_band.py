"""`softbend design`'s band (simulator.design_band): a target judged at the band's 5 % and
95 % quantiles; a band that crosses it is at risk. A stand-in band (no FE solve) with
quantiles set by hand; the CLI's wiring is the design command's."""

from __future__ import annotations

from dataclasses import dataclass

from simulator.design import Design
from simulator.design_band import target_bands
from simulator.targets import Target


@dataclass
class _Band:
    rows: dict
    method: str = "stand-in"
    solves: int = 9

    def at(self, p, quantity="angle"):
        return self.rows[(quantity, p)]


def _band_fn(calls):
    def band(design, pressures, *, blocking=None, workers=2, progress=None):
        calls.append((tuple(pressures), blocking))
        if blocking:
            return _Band(
                {("force", p): {"nominal": 0.4, "p05": 0.38, "p95": 0.42} for p in pressures}
            )
        return _Band({("angle", p): {"nominal": p, "p05": p - 2, "p95": p + 2} for p in pressures})

    return band


def test_a_band_inside_the_target_is_safe_one_that_crosses_it_at_risk():
    targets = [
        Target("angle_deg", 20.0, value=20.0, tolerance=3.0),  # 18..22 inside 17..23
        Target("angle_deg", 10.0, min=9.0),  # 8..12: the low end misses
        Target("force_N", 5.0, fixture="pinned", max=0.5),  # 0.38..0.42 inside
        Target("angle_deg", 10.0, station=0.5, value=3.0, tolerance=1.0),  # no band
    ]
    calls = []
    out = target_bands(Design().to_dict(), targets, band_fn=_band_fn(calls))
    rows = out["targets"]
    assert [r.get("at_risk") for r in rows] == [False, True, False, None]
    assert rows[1]["meets_p05"] is False and rows[1]["meets_p95"] is True
    assert rows[3]["band"] is None and "station angle" in rows[3]["why"]
    assert out["at_risk"] is True and out["solves"] == 18
    # one band per quantity: the tip angles at their pressures, the force with its fixture
    assert sorted(calls, key=str) == sorted([((10.0, 20.0), None), ((5.0,), "pinned")], key=str)


def test_a_band_that_cannot_be_made_says_why():
    from simulator.band import BandError

    def broken(*a, **kw):
        raise BandError("the nominal design did not solve at every pressure")

    out = target_bands(Design().to_dict(), [Target("angle_deg", 20.0, min=5.0)], band_fn=broken)
    assert out == {"error": "no band: the nominal design did not solve at every pressure"}
