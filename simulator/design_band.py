"""A searched design's prediction band, target by target (`softbend design`, issue 23).

The best design of simulator.inverse is solved once more over the manufacturing tolerances
(simulator.band: the surrogate, 9 FE solves per quantity, cached), and each target is judged
at the band's 5 % and 95 % quantiles as well as at the nominal value: a design whose band
crosses a target is *at risk* (a cast specimen within its drawing may miss it).

Only the tip angle and the blocking force have a band (what simulator.band computes); a
station angle or a direction target says so instead of a band.
"""

from __future__ import annotations

import time
from collections.abc import Callable


def _is_tip_angle(t) -> bool:
    return t.quantity == "angle_deg" and (t.station is None or t.station >= 1.0)


def target_bands(
    design: dict,
    targets,
    *,
    workers: int = 2,
    progress: Callable[[str], None] | None = None,
    band_fn=None,
) -> dict:
    """{method, targets: [{target, quantity, at_kPa, nominal, p05, p95, meets_p05, meets_p95,
    at_risk} or {target, band: None, why}], at_risk, solves, wall_s} for `design` (a Design's
    to_dict()) and the search's targets (simulator.targets.Target). `band_fn` replaces
    simulator.band.prediction_band (tests). A band that cannot be made gives {"error": ...}."""
    from simulator import Design
    from simulator.band import BandError, prediction_band

    band_fn = band_fn or prediction_band
    t0 = time.monotonic()
    d = Design.from_dict(design)
    wanted: dict[str | None, set[float]] = {}  # None: the free tip's angle; else a fixture
    for t in targets:
        if _is_tip_angle(t):
            wanted.setdefault(None, set()).add(float(t.at_kPa))
        elif t.quantity == "force_N":
            wanted.setdefault(t.fixture or "pinned", set()).add(float(t.at_kPa))
    bands, solves, method = {}, 0, None
    try:
        for fixture, pressures in wanted.items():
            r = band_fn(d, sorted(pressures), blocking=fixture, workers=workers, progress=progress)
            bands[fixture] = r
            solves += r.solves
            method = r.method
    except (BandError, ValueError) as exc:
        return {"error": f"no band: {exc}"}
    rows = []
    for t in targets:
        if _is_tip_angle(t):
            row = bands[None].at(float(t.at_kPa), "angle")
        elif t.quantity == "force_N":
            row = bands[t.fixture or "pinned"].at(float(t.at_kPa), "force")
        else:
            what = "a station angle" if t.quantity == "angle_deg" else "a direction"
            rows.append(
                {
                    "target": t.describe(),
                    "band": None,
                    "why": f"no band for {what}: the band is of the tip angle and the force",
                }
            )
            continue
        lo, hi = row.get("p05"), row.get("p95")
        meets_lo = lo is not None and t.meets(lo)
        meets_hi = hi is not None and t.meets(hi)
        rows.append(
            {
                "target": t.describe(),
                "quantity": t.quantity,
                "at_kPa": t.at_kPa,
                "nominal": row.get("nominal"),
                "p05": lo,
                "p95": hi,
                "meets_p05": meets_lo,
                "meets_p95": meets_hi,
                # the accepted set of a target is an interval: both ends inside, all inside
                "at_risk": not (meets_lo and meets_hi),
            }
        )
    return {
        "method": method,
        "targets": rows,
        "at_risk": any(r.get("at_risk") for r in rows),
        "solves": solves,
        "wall_s": round(time.monotonic() - t0, 2),
    }
