"""Issue 23, the fit half: intervals that cover, the cycle as the replicate, the discrepancy
term, no interval at a cap or on a bound, lack_of_fit, correlated pairs as one identified
combination, and the fit across specimens.

The statistics are checked on closed-form stand-in models (the truth is known and each fit
takes milliseconds, so coverage is counted over many data sets); the FE pieces (the path
grid, the coverage study) on the coarse 8 x 4 actuator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from simulator import Design
from simulator.fit import Observations, fit_design

TRUE_B = 1.45


def curve(b: float, p: float) -> float:
    """The stand-in: a beam-width-dependent slope with a little convexity (deg)."""
    return 1.3 * (2.0 - b) ** 1.5 * p * (1 + 0.02 * p)


def stand_in(design, angle_kPa, force_kPa):
    return {
        "angle_deg": {round(p, 6): curve(design["b_mm"], p) for p in angle_kPa},
        "force_N": {},
        "error": None,
    }


PRESSURES = [2.5, 5.0, 7.5, 10.0, 12.5, 15.0, 17.5, 20.0]


def cycles_obs(rng, cycles=4, cycle_sd=0.03, noise=0.05, soften=1.0, grouped=True):
    """Cycles of loading steps whose slope varies from cycle to cycle (a random effect the
    steps of one cycle share), softened by `soften` (an effective-pressure factor)."""
    obs = Observations()
    for g in range(cycles):
        u = rng.normal(0.0, cycle_sd)
        for p in PRESSURES:
            lab = f"r step {g}-{p}"
            obs.angle.append((p, curve(TRUE_B, soften * p) * (1 + u) + rng.normal(0, noise), lab))
            obs.level_kPa[lab] = p
            if grouped:
                obs.group[lab] = f"r cycle {g}"
    return obs


def test_the_cycle_as_replicate_covers_where_the_step_does_not():
    """A cycle-level random effect (3 % of the slope): over 60 data sets the 95 % interval
    with the cycle as the replicate contains the truth at about its nominal rate; the old
    interval with every step a replicate does not."""
    rng = np.random.default_rng(7)
    hits = {"cycle": 0, "step": 0}
    n = 60
    for _ in range(n):
        seed = int(rng.integers(1 << 30))
        for mode in hits:
            obs = cycles_obs(np.random.default_rng(seed), grouped=mode == "cycle")
            res = fit_design(Design(), obs, ["b_mm"], response=stand_in)
            assert res.replicate == mode
            ci = res.params["b_mm"].ci95
            hits[mode] += bool(ci and ci[0] <= TRUE_B <= ci[1])
    # binomial(60, 0.95): 53 or more with probability 0.98; the step interval is narrow
    print(hits)
    assert hits["cycle"] >= 53, hits
    assert hits["step"] <= 40, hits


def test_the_discrepancy_term_is_the_shift_to_the_first_loading():
    """Conditioned cycles softened by 12 % (an effective pressure the elastic stand-in
    lacks), the first loading not: the fit of the cycles is biased, the interval's
    discrepancy part is the shift that fitting the first loading would make, and the
    interval then contains the truth."""
    rng = np.random.default_rng(3)
    obs = cycles_obs(rng, cycles=3, cycle_sd=0.0, noise=0.05, soften=1.12)
    for p in PRESSURES:
        obs.reference.append((p, curve(TRUE_B, p) + rng.normal(0, 0.05), f"f {p}", "first loading"))
    res = fit_design(Design(), obs, ["b_mm"], response=stand_in)
    b = res.params["b_mm"]
    assert b.value < TRUE_B - 0.03  # the softened cycles alone are biased
    shift = b.view_shifts["first loading"]
    assert shift == pytest.approx(TRUE_B - b.value, rel=0.1)  # one Gauss-Newton step
    assert b.discrepancy_half == pytest.approx(abs(shift))
    assert b.ci95[0] <= TRUE_B <= b.ci95[1]
    lof = res.lack_of_fit
    assert "first loading below the conditioned loading" in lof["pattern"]


def test_no_interval_at_the_evaluation_cap_or_on_a_bound():
    obs = cycles_obs(np.random.default_rng(1))
    capped = fit_design(Design(), obs, ["b_mm"], response=stand_in, max_evaluations=1)
    assert capped.status == 0 and "cap of 1 evaluations" in capped.no_interval
    assert capped.params["b_mm"].ci95 is None and not capped.identifiable
    # the truth (1.45) below the bounds: the fit ends on the lower one
    bound = fit_design(Design(), obs, ["b_mm"], {"b_mm": (1.5, 1.9)}, response=stand_in)
    assert bound.params["b_mm"].value == pytest.approx(1.5, abs=1e-3)
    why = bound.params["b_mm"].why_not
    assert bound.params["b_mm"].ci95 is None and "ended on its lower bound (1.5" in why
    doc = bound.to_dict()
    assert doc["params"]["b_mm"]["ci95"] is None and doc["params"]["b_mm"]["why_not"] == why


def test_a_correlated_pair_is_one_identified_combination_and_one_direction():
    """The slope depends on b * t^0.98 and t adds only a trace of curvature: never both
    'identifiable'; the identified combination's exponent and value are the closed-form
    ones and its interval covers the truth."""

    def response(design, angle_kPa, force_kPa):
        b, t = design["b_mm"], design["t_mm"]
        k = 0.4 * b * t**0.98
        angle = {round(p, 6): k * p * (1 + 0.005 * (t - 2.0) * p / 20) for p in angle_kPa}
        return {"angle_deg": angle, "force_N": {}, "error": None}

    rng = np.random.default_rng(2)
    truth = response({"b_mm": 1.5, "t_mm": 2.0}, PRESSURES, [])["angle_deg"]
    obs = Observations()
    for g in range(3):
        for p in PRESSURES:
            lab = f"s {g} {p}"
            obs.angle.append((p, truth[round(p, 6)] + rng.normal(0, 0.05), lab))
            obs.group[lab] = f"c{g}"
    res = fit_design(Design(), obs, ["b_mm", "t_mm"], response=response)
    assert abs(res.correlations["b_mm"]["t_mm"]) > 0.99
    assert not res.params["b_mm"].identifiable and not res.params["t_mm"].identifiable
    assert "only b_mm * t_mm^" in res.params["b_mm"].why_not
    (cb,) = res.combinations
    assert cb["identified"]["exponent"] == pytest.approx(0.98, abs=0.05)
    exact = 1.5 * 2.0 ** cb["identified"]["exponent"]
    lo, hi = cb["identified"]["ci95"]
    assert lo <= exact <= hi and hi - lo < 0.05 * exact
    assert cb["not_identified"]["std_ratio"] > 10


def test_lack_of_fit_statistic_and_pattern():
    """The F statistic against an independent computation (SS_lof = SS_residual - SS_pe);
    a curve the model lacks is systematic and named, noise is not."""
    from scipy import stats

    from simulator.fit_intervals import lack_of_fit

    rng = np.random.default_rng(5)
    rows = []
    for g in range(3):
        for p in PRESSURES:
            model = 2.0 * p
            meas = 2.0 * p + 0.004 * p * p + rng.normal(0, 0.05)  # grows along the ramp
            rows.append(
                {
                    "quantity": "angle_deg",
                    "pressure_kPa": p,
                    "level_kPa": p,
                    "measured": meas,
                    "model": model,
                    "group": f"c{g}",
                }
            )
    lof = lack_of_fit(rows, 1, [])
    e = np.array([r["measured"] - r["model"] for r in rows])
    lv = np.array([r["level_kPa"] for r in rows])
    ss_pe = sum(((e[lv == v] - e[lv == v].mean()) ** 2).sum() for v in set(lv))
    ss_lof = float((e**2).sum()) - ss_pe
    F = (ss_lof / (8 - 1)) / (ss_pe / (24 - 8))
    assert lof["statistic"] == pytest.approx(F, rel=1e-9)
    assert lof["p"] == pytest.approx(stats.f.sf(F, 7, 16), rel=1e-6)
    assert lof["systematic"] and "residuals grow along the ramp" in lof["pattern"]
    calm_rng = np.random.default_rng(6)
    for r in rows:
        r["measured"] = r["model"] + calm_rng.normal(0, 0.05)
    calm = lack_of_fit(rows, 1, [])
    print(calm)
    assert not calm["systematic"] and calm["pattern"].startswith("no pattern")


def test_runs_give_cycles_levels_and_reference_views(tmp_path):
    """The elastic reading (`--rubber elastic`; the default reads runs with precondition
    steps through the rubber law, tests/test_fit_law.py): precondition steps and a plain
    run's first cycle are left out of the fit but kept as the first loading; down steps are
    the down branch."""
    from rig.commands.fit import observations_from_runs
    from rig.runs import RunWriter

    def write(phases):
        with RunWriter(tmp_path, "ramp", design=Design().to_dict()) as w:
            i = 0
            for cycle, phase in phases:
                for direction, p in (("up", 0.0), ("up", 10.0), ("up", 20.0), ("down", 10.0)):
                    w.step(
                        {"step": i, "cycle": cycle, "direction": direction, "phase": phase}
                        | {
                            "setpoint_kPa": p,
                            "calibrator_kPa": p + 0.01,
                            "angle_deg": p + cycle,
                            "angle_ok": True,
                        }
                    )
                    i += 1
        return w.path

    pre = write([(0, "precondition"), (1, "precondition"), (2, "test"), (3, "test")])
    plain = write([(0, "test"), (1, "test")])
    obs, _, notes = observations_from_runs([pre, plain], rubber_law=False)
    # fitted: the test cycles 2, 3 of the first run, cycle 1 of the plain one; 3 up each
    assert len(obs.angle) == 9
    assert sorted(set(obs.group.values())) == sorted(
        [f"{pre.name} cycle 2", f"{pre.name} cycle 3", f"{plain.name} cycle 1"]
    )
    assert {obs.level_kPa[lab] for _, _, lab in obs.angle} == {0.0, 10.0, 20.0}
    views = [v for *_, v in obs.reference]
    assert views.count("first loading") == 6  # precondition cycle 0 and plain cycle 0, up
    assert views.count("down branch") == 3
    assert "precondition steps left out" in notes[0] and "conditioning cycle 0" in notes[1]
    every, _, _ = observations_from_runs([plain], all_cycles=True)
    assert len(every.angle) == 6


def test_population_statistics_by_hand():
    from rig.fit_population import population, tolerance_band

    band = tolerance_band("b_mm", 1.57)
    assert band == pytest.approx((1.47, 1.67))
    pop = population([1.5, 1.6, 1.7], 1.57, band)
    assert pop["mean"] == pytest.approx(1.6) and pop["sd"] == pytest.approx(0.1)
    # t(0.975, 2) = 4.3027; chi2(0.975, 2) = 7.3778, chi2(0.025, 2) = 0.050636
    assert pop["mean_ci95"] == pytest.approx([1.6 - 0.24842, 1.6 + 0.24842], abs=1e-4)
    assert pop["sd_ci95"] == pytest.approx([0.052066, 0.62849], rel=1e-3)
    assert pop["sd_allowed"] == pytest.approx(0.1 / 3)
    assert "scatter is wider than the drawing" in pop["verdict"]
    assert not pop["within_drawing"]
    lo, hi = tolerance_band("E_MPa", 7.02)  # 70A +/- 5 Shore A along Table 1
    assert lo < 7.02 < hi


def meta(sid):
    return {"meta": {"specimen_id": sid}}


def test_fit_per_specimen_across_runs_of_three_specimens(tmp_path, capsys):
    from rig.fit_population import fit_per_specimen, runs_by_specimen
    from rig.runs import RunWriter

    truth = {"S1": 1.50, "S2": 1.55, "S3": 1.60}
    rng = np.random.default_rng(4)
    dirs = []
    for sid, b in truth.items():
        with RunWriter(tmp_path, "ramp", design=Design().to_dict(), extra=meta(sid)) as w:
            i = 0
            for cycle in range(3):
                for p in PRESSURES:
                    w.step(
                        {"step": i, "cycle": cycle, "direction": "up", "setpoint_kPa": p}
                        | {
                            "calibrator_kPa": p,
                            "angle_ok": True,
                            "angle_deg": curve(b, p) + rng.normal(0, 0.05),
                        }
                    )
                    i += 1
        dirs.append(w.path)
    groups = runs_by_specimen(dirs)
    assert list(groups) == ["S1", "S2", "S3"]
    doc = fit_per_specimen(
        groups, ["b_mm"], {"b_mm": (1.0, 1.95)}, response=stand_in, all_cycles=True
    )
    vals = []
    for sid, b in truth.items():
        p = doc["specimens"][sid]["params"]["b_mm"]
        assert p["ci95"][0] <= b <= p["ci95"][1]
        vals.append(p["value"])
    pop = doc["population"]["b_mm"]
    assert pop["mean"] == pytest.approx(np.mean(vals)) and pop["sd"] == pytest.approx(
        np.std(vals, ddof=1)
    )
    assert pop["band"] == pytest.approx([1.47, 1.67]) and pop["outside_band"] == []
    from rig.commands.fit import print_population

    print_population(doc, ["b_mm"])
    out = capsys.readouterr().out
    assert "population b_mm: 3 specimen(s), mean" in out and "band 1.47 .. 1.67" in out
    # the same runs found through the catalogue, by specimen and by campaign
    from rig.catalogue import Catalogue
    from rig.fit_population import runs_from_catalogue

    cat = Catalogue(tmp_path)
    for sid in truth:
        cat.add_specimen(sid, hardness="70A", n=8)
    for d in dirs:
        cat.index_run(d)
    assert runs_from_catalogue(tmp_path, ["S2"]) == [dirs[1]]
    from rig.errors import BadInput

    with pytest.raises(BadInput, match="campaign 'nope' has no run"):
        runs_from_catalogue(tmp_path, [], "nope")


def test_softbend_fit_per_specimen_bad_input_is_one_line(tmp_path, capsys):
    from rig.cli import main

    assert main(["fit", "--specimen", "S1"]) == 2
    err = capsys.readouterr().err
    assert "--per-specimen" in err and len(err.strip().splitlines()) == 1
    assert main(["fit", "--per-specimen", "--data", str(tmp_path)]) == 2
    assert "give run folders" in capsys.readouterr().err
    assert main(["fit", "--per-specimen", "--specimen", "NOPE", "--data", str(tmp_path)]) == 2


# --------------------------------------------------------------------------- the FE pieces


def test_the_path_grid_interpolates_within_its_stated_error():
    """model_response solves on the PATH_GRID_KPA grid (when it has fewer load steps than
    the pressures wanted) and interpolates: against a direct solve at odd pressures, within
    the linear-interpolation bound max|a''| h^2 / 8 from the path's own second differences
    (coarse actuator, more curved than the prototype)."""
    from simulator import solve_path
    from simulator.fit import PATH_GRID_KPA, model_response, path_grid

    assert path_grid([3.7, 11.2]) == [0.0, 2.5, 5.0, 7.5, 10.0, 12.5]
    d = Design(m=8, n=4)
    grid = solve_path(d, path_grid([11.2]))
    a = np.array([pt.angle_deg for pt in grid.points])
    curvature = np.max(np.abs(np.diff(a, 2))) / PATH_GRID_KPA**2
    bound = curvature * PATH_GRID_KPA**2 / 8
    odd = [1.1, 2.3, 3.7, 5.2, 6.9, 8.1, 9.4, 11.2]  # more than the 6 grid nodes: the grid
    got = model_response(d.to_dict(), odd, [])["angle_deg"]
    direct = solve_path(d, [0.0, *odd])
    for pt in direct.points[1:]:
        err = abs(got[round(pt.pressure_kPa, 6)] - pt.angle_deg)
        assert err <= 1.2 * bound, (pt.pressure_kPa, err, bound)
    assert bound < 0.05  # below the rig's angle scatter


def test_the_coverage_study_runs_one_tiny_specimen():
    """The bench's pipeline on one coarse specimen: the virtual run with the rubber layer
    (precondition then test cycles), softend fit's reading of it, the fit; the rubber
    layer's Mullins softening shows as a systematic lack of fit."""
    from rig.fit_coverage import coverage_study

    res = coverage_study(
        1, ["b_mm"], cycles=2, workers=1, coarse=True, max_evaluations=3, peak_kPa=5.0
    )
    (r,) = res["results"]
    assert r["path_converged"] and r["lack_of_fit"] is not None
    b = r["params"]["b_mm"]
    assert math.isfinite(b["value"]) and b["truth"] != Design().b_mm
    assert set(res["b_mm"]) >= {"coverage", "mean_abs_error_pct", "coverage_ci95"}
    json.dumps(res)  # --json prints it
