"""The prediction band (simulator/band.py): its statistics against closed forms on stand-in
responses, the surrogate against the recorded 256-sample Monte Carlo of the FE model
(simulator/band_reference.json, `python -m simulator.band_bench`), the tolerance table's
one home, and `softbend simulate --band`'s bad input. No FE solve here (each is ~1-3 s)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from simulator import Design
from simulator.band import (
    SURROGATE_STEP_SIGMA,
    eval_quadratic,
    prediction_band,
    quadratic_from_points,
    surrogate_points,
)
from simulator.tolerances import SIGMAS_IN_BAND, TOLERANCES, shore_of

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "simulator" / "band_reference.json"
Z95 = 1.6448536269514722  # the standard normal's 95 % quantile
NOMINAL = Design()
# the stand-in's sensitivity to each deviation, in deg per sigma at each pressure unit
GRAD = {"T_mm": -0.6, "b_mm": -1.0, "t_mm": -0.3, "E_MPa": -1.5}


def z_of(d: dict) -> dict:
    """The deviations (sigmas) of a design dict from the nominal, read back."""
    out = {}
    for k, (band, _u, _s) in TOLERANCES.items():
        if k == "E_MPa":
            delta = shore_of(d[k]) - shore_of(NOMINAL.E_MPa)
        else:
            delta = d[k] - getattr(NOMINAL, k)
        out[k] = delta * SIGMAS_IN_BAND / band
    return out


def linear_stand_in(design, angle_kPa, force_kPa, fixture="pinned"):
    """angle = p (1 + sum g_i z_i / 25): linear in the deviations."""
    z = z_of(design)
    lin = sum(GRAD[k] * z[k] for k in GRAD)
    ang = {round(float(p), 6): float(p) * (1 + lin / 25.0) for p in angle_kPa}
    frc = {round(float(p), 6): 0.1 * float(p) * (1 + 0.5 * lin / 25.0) for p in force_kPa}
    return {"angle_deg": ang, "force_N": frc, "error": None}


def test_the_tolerance_table_has_one_home():
    import rig.specimen
    import simulator.tolerances

    assert rig.specimen.TOLERANCES is simulator.tolerances.TOLERANCES
    assert rig.specimen.SIGMAS_IN_BAND == simulator.tolerances.SIGMAS_IN_BAND == 3.0


def test_the_quadratic_is_exact_for_a_quadratic():
    rng = np.random.default_rng(3)
    g = rng.normal(size=4)
    h = rng.normal(size=(4, 4))
    h = h + h.T
    f = lambda z: 2.0 + z @ g + 0.5 * z @ h @ z  # noqa: E731
    pts = surrogate_points(cross_terms=True)
    assert len(pts) == 15 and len(surrogate_points()) == 9
    assert np.abs(pts).max() == SURROGATE_STEP_SIGMA
    f0, gg, hh = quadratic_from_points(np.array([f(p) for p in pts]))
    z = rng.normal(size=(50, 4))
    assert np.allclose(eval_quadratic(f0, gg, hh, z), [f(x) for x in z], atol=1e-10)
    # without the pair points: the gradient and the diagonal are still exact
    f0, gg, hh = quadratic_from_points(np.array([f(p) for p in surrogate_points()]))
    assert np.allclose(gg, g) and np.allclose(np.diag(hh), np.diag(h))


@pytest.mark.parametrize("method", ["surrogate", "montecarlo"])
def test_a_linear_response_gives_the_normal_quantiles(method, tmp_path):
    res = prediction_band(
        NOMINAL, [10, 25], blocking="pinned", method=method, samples=400, workers=1,
        response=linear_stand_in, cache_dir=tmp_path,
    )  # fmt: skip
    sigma_lin = math.sqrt(sum(v * v for v in GRAD.values()))  # sd of sum g_i z_i
    # quantile standard errors: sqrt(q(1-q)/N) / phi(z_q) sigma: 0.015 sigma (20000 surrogate
    # draws), 0.106 sigma (400 Monte Carlo samples); the tolerance is about 3 of them
    tol = 0.05 if method == "surrogate" else 0.35
    for p in (10.0, 25.0):
        r = res.at(p)
        s = p * sigma_lin / 25.0
        assert r["nominal"] == pytest.approx(p)
        assert r["p05"] == pytest.approx(p - Z95 * s, abs=tol * s)
        assert r["p50"] == pytest.approx(p, abs=tol * s)
        assert r["p95"] == pytest.approx(p + Z95 * s, abs=tol * s)
        f = res.at(p, "force")
        assert f["p95"] - f["p05"] == pytest.approx(
            0.1 * p * 0.5 * 2 * Z95 * sigma_lin / 25, rel=0.2
        )
    assert res.solves == (9 if method == "surrogate" else 401) and res.failed == 0


def test_a_failing_draw_is_counted_and_a_failing_surrogate_point_is_an_error(tmp_path):
    def flaky(design, a, f, fixture="pinned"):
        out = linear_stand_in(design, a, f, fixture)
        if z_of(design)["T_mm"] > 1.0:  # a thick wall "does not converge" at 25 kPa
            out["angle_deg"].pop(25.0, None)
            out["error"] = "path stopped at 10 kPa (stand-in)"
        return out

    res = prediction_band(
        NOMINAL, [10, 25], method="montecarlo", samples=200, workers=1, response=flaky,
        cache_dir=tmp_path,
    )  # fmt: skip
    expected = int(
        (np.clip(np.random.default_rng(0).standard_normal((200, 4)), -3, 3)[:, 0] > 1).sum()
    )
    assert res.failed == expected > 0 and res.at(25.0)["n"] == 200 - expected
    assert res.at(10.0)["n"] == 200 and "did not solve" in res.notes[0]
    from simulator.band import BandError

    def bad(design, a, f, fixture="pinned"):
        out = linear_stand_in(design, a, f, fixture)
        if z_of(design)["E_MPa"] > 1.0:
            out["angle_deg"] = {}
        return out

    with pytest.raises(BandError, match="surrogate point"):
        prediction_band(NOMINAL, [10], workers=1, response=bad, cache_dir=tmp_path)


@pytest.fixture(scope="module")
def reference():
    if not REFERENCE.is_file():
        pytest.fail(f"{REFERENCE} is missing: run `python -m simulator.band_bench`")
    return json.loads(REFERENCE.read_text())


def test_the_surrogate_agrees_with_the_fe_monte_carlo_within_10_percent_of_the_width(reference):
    """The recorded FE responses: the surrogate's 9 and the Monte Carlo's (256 planned).
    The surrogate is rebuilt here from its 9 values; the Monte Carlo's quantiles from its."""
    ps = reference["pressures_kPa"]
    f0, g, h = quadratic_from_points(np.array(reference["surrogate_angle_deg"]))
    from simulator.band import band_rows, draw_deviations

    sur = band_rows(ps, f0, eval_quadratic(f0, g, h, draw_deviations(20000, 0)))
    mc_vals = np.array(reference["mc_angle_deg"])
    mc = band_rows(ps, f0, mc_vals)
    assert reference["samples"] >= 50
    for r, s in zip(mc, sur):
        width = r["p95"] - r["p05"]
        assert width > 0
        for q in ("p05", "p50", "p95"):
            assert abs(s[q] - r[q]) <= 0.10 * width, (r["pressure_kPa"], q, s[q], r[q])
    # coverage, not just width: the share of the FE Monte Carlo's designs inside the
    # surrogate's 5-95 % band is 90 % within 3 binomial standard errors
    n = len(mc_vals)
    lo = np.array([s["p05"] for s in sur])
    hi = np.array([s["p95"] for s in sur])
    share = ((mc_vals >= lo) & (mc_vals <= hi)).mean(axis=0)
    se = math.sqrt(0.9 * 0.1 / n)
    assert np.all(np.abs(share - 0.90) <= 3 * se), share
    # pointwise: the quadratic at the Monte Carlo's own draws, against the FE
    at = eval_quadratic(f0, g, h, np.array(reference["mc_z"]))
    rms = np.sqrt(np.mean((at - mc_vals) ** 2, axis=0))
    widths = np.array([r["p95"] - r["p05"] for r in mc])
    assert np.all(rms <= 0.05 * widths), rms


def test_simulate_band_bad_input_is_one_line_and_exit_2(capsys):
    from rig.cli import main

    for args, why in [
        (["--samples", "1"], "--samples must be between 2"),
        (["--method", "surrogate", "--samples", "64"], "does not go with --method surrogate"),
        (["--png", "x.png"], "do not go with --band"),
    ]:
        assert main(["simulate", "--band", *args]) == 2
        err = capsys.readouterr().err
        assert why in err and len(err.strip().splitlines()) == 1


def test_a_registered_specimen_on_the_virtual_rig_is_drawn_from_its_id():
    import argparse

    from rig.commands._design import RunSetup, add_specimen
    from rig.specimen import seed_of_id

    setup = RunSetup(NOMINAL, ["default"], None, None, {})
    setup.lab_specimen = {"id": "S70-7"}
    add_specimen(setup, argparse.Namespace(specimen=None, seed=None))
    assert setup.specimen.seed == seed_of_id("S70-7")
    other = RunSetup(NOMINAL, ["default"], None, None, {})
    other.lab_specimen = {"id": "S70-8"}
    add_specimen(other, argparse.Namespace(specimen=None, seed=None))
    assert other.specimen.design != setup.specimen.design
    # an explicit --seed still wins
    add_specimen(setup, argparse.Namespace(specimen=None, seed=3))
    assert setup.specimen.seed == 3
