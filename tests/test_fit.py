"""simulator.fit and `softbend fit`: recovering known Design parameters from runs.

The fast tests use a closed-form stand-in model (so the statistics are checked exactly);
one test fits a run folder written from the real FE model with a perturbed b_mm."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from simulator import Design
from simulator.fit import FitError, Observations, fit_design

TRUE_B, TRUE_E = 1.45, 9.0


def stand_in_response(design, angle_kPa, force_kPa):
    """Angle grows with pressure, less for a wider beam and a stiffer cell, and the softer
    the cell the more convex the curve (no mechanics; b and E act differently)."""
    b, E = design["b_mm"], design["E_MPa"]
    k = 1.3 * (2.0 - b) ** 1.5 * (7.0 / E) ** 0.6
    c = 0.06 * 7.0 / E
    return {
        "angle_deg": {round(p, 6): k * p * (1 + c * p) for p in angle_kPa},
        "force_N": {round(p, 6): 0.1 * k * p for p in force_kPa},
        "error": None,
    }


def product_response(design, angle_kPa, force_kPa):
    """Only b * t matters: b and t cannot be told apart from any data."""
    k = 0.4 * design["b_mm"] * design["t_mm"]
    return {"angle_deg": {round(p, 6): k * p for p in angle_kPa}, "force_N": {}, "error": None}


def observed(response, truth: dict, pressures, noise_deg=0.05, force_pressures=(), seed=1):
    rng = random.Random(seed)
    d = {**Design().to_dict(), **truth}
    resp = response(d, pressures, force_pressures)
    obs = Observations()
    for i, p in enumerate(pressures):
        obs.angle.append((p, resp["angle_deg"][round(p, 6)] + rng.gauss(0, noise_deg), f"s{i}"))
    for i, p in enumerate(force_pressures):
        obs.force.append((p, resp["force_N"][round(p, 6)] + rng.gauss(0, 0.005), f"f{i}"))
    return obs


PRESSURES = [2.0, 5.0, 8.0, 11.0, 14.0, 17.0, 20.0, 23.0]


def test_two_parameters_recovered_within_their_intervals():
    obs = observed(stand_in_response, {"b_mm": TRUE_B, "E_MPa": TRUE_E}, PRESSURES, 0.05, [5, 15])
    res = fit_design(Design(), obs, ["b_mm", "E_MPa"], response=stand_in_response)
    b, E = res.params["b_mm"], res.params["E_MPa"]
    assert b.identifiable and E.identifiable and res.identifiable
    assert b.ci95[0] < TRUE_B < b.ci95[1] and E.ci95[0] < TRUE_E < E.ci95[1]
    assert b.ci95[1] - b.ci95[0] < 0.2  # and the interval says something
    # b and E both scale the slope: strongly (but not perfectly) correlated
    assert res.correlations["b_mm"]["b_mm"] == pytest.approx(1.0)
    assert 0.5 < abs(res.correlations["b_mm"]["E_MPa"]) < 1.0
    assert res.rms_deg < 0.1 and res.rms_N is not None
    assert len(res.residuals) == len(obs) and res.design["b_mm"] == b.value
    doc = res.to_dict()
    assert set(doc) >= {"params", "rms_deg", "design"} and len(doc["params"]["b_mm"]["ci95"]) == 2


def test_a_rank_deficient_jacobian_is_not_identifiable():
    obs = observed(product_response, {"b_mm": 1.5, "t_mm": 2.0}, PRESSURES)
    res = fit_design(Design(), obs, ["b_mm", "t_mm"], response=product_response)
    assert not res.identifiable and res.jacobian_rank == 1
    for p in res.params.values():
        assert p.ci95 is None and "rank deficient" in p.why_not


def test_an_interval_wider_than_the_bounds_is_not_identifiable():
    # mu barely matters to this stand-in (a touch of curvature): the noise swamps it
    def response(design, angle_kPa, force_kPa):
        r = stand_in_response(design, angle_kPa, force_kPa)
        mu = design["mu_MPa"]
        r["angle_deg"] = {p: a * (1 + 1e-4 * mu * p * p) for p, a in r["angle_deg"].items()}
        return r

    obs = observed(response, {"b_mm": TRUE_B}, PRESSURES, noise_deg=0.5)
    res = fit_design(Design(), obs, ["b_mm", "mu_MPa"], response=response)
    assert res.params["b_mm"].identifiable
    mu = res.params["mu_MPa"]
    # unconstrained, it also wanders onto a bound: either reason, never an interval
    assert not mu.identifiable and mu.ci95 is None
    assert "% of its bounds" in mu.why_not or "ended on its lower bound" in mu.why_not


def test_jacobian_columns_in_worker_processes_give_the_same_fit():
    obs = observed(stand_in_response, {"b_mm": TRUE_B, "E_MPa": TRUE_E}, PRESSURES)
    one = fit_design(Design(), obs, ["b_mm", "E_MPa"], response=stand_in_response)
    two = fit_design(Design(), obs, ["b_mm", "E_MPa"], response=stand_in_response, workers=2)
    for k in ("b_mm", "E_MPa"):
        assert two.params[k].value == pytest.approx(one.params[k].value, rel=1e-9)


@pytest.mark.parametrize(
    "names, bounds, why",
    [
        (["L_mm"], None, "cannot fit 'L_mm'"),
        (["b_mm"], {"b_mm": (1.8, 1.2)}, "LO < HI"),
        (["b_mm"], {"b_mm": (1.0, 2.5)}, "not a valid design"),  # b >= g = 2
        ([], None, "no parameter"),
    ],
)
def test_a_fit_that_cannot_run_is_refused_in_one_line(names, bounds, why):
    obs = observed(stand_in_response, {}, PRESSURES)
    with pytest.raises(FitError, match=why) as err:
        fit_design(Design(), obs, names, bounds, response=stand_in_response)
    assert "\n" not in str(err.value)
    with pytest.raises(FitError, match="no measured point"):
        fit_design(Design(), Observations(), ["b_mm"], response=stand_in_response)


# --------------------------------------------------------------------------- the CLI, real model


def write_ramp_run(parent, design: Design, pressures, noise_deg, seed=0):
    """A ramp run folder of a simulated specimen: loading steps from the FE model plus
    noise, and one unloading step with a wrong angle that the fit must not use."""
    from rig.runs import RunWriter
    from simulator import solve_path

    rng = np.random.default_rng(seed)
    res = solve_path(design, [0.0, *pressures])
    assert res.converged, res.reason
    with RunWriter(parent, "ramp", design=design.to_dict()) as w:
        for i, pt in enumerate(res.points):
            w.step(
                {
                    "step": i,
                    "cycle": 0,
                    "direction": "up",
                    "setpoint_kPa": pt.pressure_kPa,
                    "calibrator_kPa": pt.pressure_kPa,
                    "angle_deg": pt.angle_deg + (rng.normal(0, noise_deg) if i else 0.0),
                    "angle_ok": True,
                    "settled": True,
                }
            )
        w.step(
            {
                "step": len(res.points),
                "cycle": 0,
                "direction": "down",
                "setpoint_kPa": pressures[0],
                "calibrator_kPa": pressures[0],
                "angle_deg": 80.0,
                "angle_ok": True,
            }
        )
    return w.path


def test_softbend_fit_recovers_a_twin_specimens_beam_width(tmp_path, capsys):
    from rig.cli import main

    # the twin's specimen: b_mm 1.45 instead of the default 1.57. A coarse actuator (8 x 4
    # cells, 1014 DOFs, 0.5 s a path) keeps the test fast; the fit does not depend on it.
    specimen = Design(m=8, n=4, b_mm=TRUE_B)
    run = write_ramp_run(tmp_path / "runs", specimen, [4.0, 8.0, 12.0, 16.0], 0.05)
    # the run records the specimen's true design; the fit must not read b from it
    manifest = json.loads((run / "manifest.json").read_text())
    manifest["design"]["b_mm"] = 1.57
    (run / "manifest.json").write_text(json.dumps(manifest))
    out = tmp_path / "fitted.toml"
    code = main(
        ["fit", str(run), "--params", "b_mm", "--bounds", "b_mm=1.3:1.7", "--workers", "1"]
        + ["--json", "--out", str(out)]
    )
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    b = doc["params"]["b_mm"]
    assert b["ci95"][0] < TRUE_B < b["ci95"][1], b
    assert b["ci95"][1] - b["ci95"][0] < 0.05
    assert doc["rms_deg"] < 0.2 and len(doc["residuals"]) == 5  # 0, 4, 8, 12, 16 kPa, no "down"
    fitted = Design.from_toml(out)  # what `simulate --design` reads
    assert fitted.b_mm == pytest.approx(b["value"]) and (fitted.m, fitted.n) == (8, 4)


@pytest.mark.parametrize(
    "extra, why",
    [
        (["--bounds", "b_mm=1.2"], "KEY=LO:HI"),
        (["--params", "b_mm", "--bounds", "t_mm=1:2"], "not among --params"),
        (["--params", "wall"], "cannot fit 'wall'"),
        (["--fixture", "glued"], "--fixture must be one of pinned, clamped, contact"),
    ],
)
def test_softbend_fit_bad_input_is_one_line_exit_2(tmp_path, capsys, extra, why):
    from rig.cli import main
    from rig.runs import RunWriter

    with RunWriter(tmp_path, "ramp") as w:
        for i, p in enumerate([0, 5, 10]):
            w.step(
                {"step": i, "direction": "up", "calibrator_kPa": p, "angle_deg": p, "angle_ok": 1}
            )
    assert main(["fit", str(w.path), "--workers", "1", *extra]) == 2
    err = capsys.readouterr().err
    assert why in err and len(err.strip().splitlines()) == 1
    assert main(["fit", str(tmp_path / "nowhere")]) == 2


def test_runs_give_loading_angles_and_block_forces(tmp_path):
    from rig.commands.fit import observations_from_runs
    from rig.runs import RunWriter

    d = Design(b_mm=1.5).to_dict()
    with RunWriter(tmp_path, "ramp", design=d) as ramp:
        rows = [("up", 0.1, 0.0, True), ("up", 10.2, 12.5, True), ("up", 20.1, 30.0, False)]
        rows += [("up", None, 14.0, True), ("down", 10.0, 15.0, True)]
        for i, (direction, p, a, ok) in enumerate(rows):
            ramp.step(
                {"step": i, "direction": direction, "calibrator_kPa": p, "angle_deg": a}
                | {"angle_ok": ok}
            )
    with RunWriter(tmp_path, "block", design=d) as block:
        for i, (p, f) in enumerate([(5.0, 0.4), (25.1, 3.2)]):
            block.step({"step": i, "direction": "up", "calibrator_kPa": p, "force_N": f})
    obs, base, notes = observations_from_runs([ramp.path, block.path])
    # loading steps with a calibrator pressure and an accepted angle; never the unloading
    assert [(p, a) for p, a, _ in obs.angle] == [(0.1, 0.0), (10.2, 12.5)]
    assert [(p, f) for p, f, _ in obs.force] == [(5.0, 0.4), (25.1, 3.2)]
    assert obs.angle[1][2] == f"{ramp.run_id} step 1"
    assert base["b_mm"] == 1.5 and len(notes) == 2
    with RunWriter(tmp_path, "ramp", design=Design(b_mm=1.6).to_dict()) as other:
        pass
    from rig.errors import BadInput

    with pytest.raises(BadInput, match="different designs"):
        observations_from_runs([ramp.path, other.path])


# --------------------------------------------------------------------------- pressures near zero


def test_readings_within_the_calibrators_noise_of_zero_are_zero():
    from simulator.fit import ZERO_BAND_MIN_KPA, screen_pressures, zero_band_kPa

    assert zero_band_kPa(None) == ZERO_BAND_MIN_KPA == 0.05
    assert zero_band_kPa(0.1) == pytest.approx(0.3) and zero_band_kPa(0.001) == 0.05
    obs = Observations(
        angle=[(-0.005, 0.0, "r step 0"), (0.03, 0.1, "r step 1"), (-0.2, 0.0, "r step 2")]
        + [(-0.2, 0.0, "r step 3"), (-2.0, 0.0, "r step 4"), (0.3, 0.4, "r step 5")],
        force=[(-0.04, 0.0, "b step 0"), (5.0, 0.4, "b step 1")],
        pressure_std_kPa={"r step 2": 0.1, "r step 4": 0.1},  # step 2: 3 std = 0.3 kPa
    )
    kept, measured, warnings = screen_pressures(obs)
    assert [(p, lab) for p, _, lab in kept.angle] == [
        (0.0, "r step 0"),
        (0.0, "r step 1"),
        (0.0, "r step 2"),
        (0.3, "r step 5"),
    ]
    assert [p for p, _, _ in kept.force] == [0.0, 5.0]
    assert measured == [-0.005, 0.03, -0.2, 0.3, -0.04, 5.0]
    # -0.2 kPa without a std (band 0.05) and -2 kPa (band 0.3) are not noise: named, left out
    assert len(warnings) == 2 and "r step 3:" in warnings[0] and "r step 4:" in warnings[1]
    assert "-2 kPa" in warnings[1] and "left out" in warnings[1]


def test_a_fit_leaves_out_a_negative_pressure_and_solves_rest_readings_at_zero(capsys):
    obs = observed(stand_in_response, {"b_mm": TRUE_B}, PRESSURES)
    obs.angle += [(-0.005, 0.0, "rest 0"), (-2.0, 0.0, "rest 1")]

    def response(design, angle_kPa, force_kPa):  # the FE model's refusal of p < 0
        if min(angle_kPa) < 0:
            return {"angle_deg": {}, "force_N": {}, "error": "pressures must be >= 0 kPa"}
        return stand_in_response(design, angle_kPa, force_kPa)

    res = fit_design(Design(), obs, ["b_mm"], response=response)
    assert res.identifiable and res.params["b_mm"].ci95[0] < TRUE_B < res.params["b_mm"].ci95[1]
    assert len(res.residuals) == len(PRESSURES) + 1 and len(res.warnings) == 1
    assert res.warnings[0].startswith("rest 1: the pressure read -2 kPa")
    rest = res.residuals[-1]
    assert (rest["label"], rest["pressure_kPa"], rest["measured_pressure_kPa"]) == (
        "rest 0",
        0.0,
        -0.005,
    )
    assert rest["model"] == 0.0 and res.to_dict()["warnings"] == res.warnings
    from rig.commands.fit import print_human

    print_human(res)  # the human table says what was left out
    assert f"left out: {res.warnings[0]}" in capsys.readouterr().out


def write_cycles_run(parent, path, rest_readings, noise_deg, seed, std_kPa=0.004):
    """A ramp run of `len(rest_readings)` cycles on the FE path `path` (solve_path's result
    at 0 and the loading pressures): each cycle starts at rest, where the calibrator reads
    that cycle's rest reading (noise around zero, or a fault), then loads and unloads."""
    from rig.runs import RunWriter

    rng = np.random.default_rng(seed)
    pts = path.points
    step = 0
    with RunWriter(parent, "ramp", design=path.design.to_dict()) as w:
        for cycle, rest in enumerate(rest_readings):
            for i, pt in enumerate(pts):
                w.step(
                    {
                        "step": step,
                        "cycle": cycle,
                        "direction": "up",
                        "setpoint_kPa": pt.pressure_kPa,
                        "calibrator_kPa": rest if i == 0 else pt.pressure_kPa,
                        "calibrator_std_kPa": std_kPa,
                        "angle_deg": pt.angle_deg + (rng.normal(0, noise_deg) if i else 0.0),
                        "angle_ok": True,
                        "settled": True,
                    }
                )
                step += 1
            for pt in pts[-2::-1]:  # unloading: never fitted
                w.step(
                    {"step": step, "cycle": cycle, "direction": "down"}
                    | {"calibrator_kPa": pt.pressure_kPa, "angle_deg": pt.angle_deg + 3.0}
                    | {"angle_ok": True, "calibrator_std_kPa": std_kPa}
                )
                step += 1
    return w.path


def test_softbend_fit_of_two_cycle_ramps_with_rest_readings_below_zero(tmp_path, capsys):
    """Issue 20: a two-cycle ramp whose calibrator read -0.005 kPa at rest ended the fit
    with "pressures must be >= 0 kPa"; a run whose calibrator read -2 kPa at rest is named
    in a warning, that step left out, and the fit goes on (the real FE model)."""
    from rig.cli import main
    from simulator import solve_path

    specimen = Design(m=8, n=4, b_mm=TRUE_B)  # the coarse twin of the test above
    path = solve_path(specimen, [0.0, 4.0, 8.0, 12.0, 16.0])
    assert path.converged, path.reason
    noisy = write_cycles_run(tmp_path / "runs", path, [-0.005, -0.005], 0.05, seed=1)
    faulty = write_cycles_run(tmp_path / "runs", path, [-0.005, -2.0], 0.05, seed=2)
    code = main(
        ["fit", str(noisy), str(faulty), "--params", "b_mm", "--bounds", "b_mm=1.3:1.7"]
        + ["--workers", "1", "--json", "--all-cycles"]  # both cycles (not only conditioned)
    )
    cap = capsys.readouterr()
    assert code == 0, cap.err
    doc = json.loads(cap.out)
    b = doc["params"]["b_mm"]
    assert abs(b["value"] - TRUE_B) < 0.03, b
    # the unloading steps (3 deg above the loading) are not fitted but are the down-branch
    # view of the discrepancy term: on this coarse actuator, whose angle barely depends on
    # b, a 3 deg loop leaves b barely constrained; an interval, where given, covers
    assert (
        b["ci95"] is None
        and "of its bounds" in b["why_not"]
        or (b["ci95"][0] < TRUE_B < b["ci95"][1])
    ), b
    assert "down branch above the conditioned loading" in doc["lack_of_fit"]["pattern"]
    assert doc["rms_deg"] < 0.2
    bad = f"{faulty.name} step 9"  # cycle 1 (5 up, 4 down a cycle): its rest step
    assert len(doc["warnings"]) == 1 and doc["warnings"][0].startswith(f"{bad}: ")
    assert f"warning: {bad}: the pressure read -2 kPa" in cap.err
    labels = [r["label"] for r in doc["residuals"]]
    assert len(labels) == 4 * 5 - 1 and bad not in labels  # 2 runs x 2 cycles x 5 steps
    rest = [r for r in doc["residuals"] if r["measured_pressure_kPa"] == -0.005]
    assert len(rest) == 3 and all(r["pressure_kPa"] == 0.0 for r in rest)
    assert all(abs(r["model"]) < 1e-9 for r in rest)
