"""Issue 23, the fit's rubber: the elastic model through the rubber law (simulator.fit_law)
fitted to a run's whole history. Its intervals are counted over many virtual specimens on a
closed-form stand-in of the FE path (milliseconds a fit), and once on the FE model (slow).

What the virtual specimens differ in: the beam width and their rubber's batch (Mullins
softening, play and creep drawn, rig.fit_coverage.specimen_rubber); the fit is told none
of them. The law's form is the twin's (stated in simulator/rubber.py): these tests check
the fit's reading of a history, its arithmetic and its intervals, not the law's form."""

from __future__ import annotations

import math

import numpy as np
import pytest

# the closed-form stand-in of the FE path the fit tests share
from test_fit_honest import TRUE_B, curve, stand_in  # noqa: E402

from simulator import Design
from simulator.fit_law import fit_specimen


def virtual_run(tmp_path, seed: int, b: float = TRUE_B, cycles: int = 3):
    """A precondition + test run of a specimen whose elastic path is curve(b, .), through
    its own rubber (the study's batch scatter), written as a run folder."""
    from rig.fit_coverage import specimen_rubber, virtual_ramp_steps
    from rig.plans import Plan
    from rig.runs import RunWriter

    pre, ramp = Plan.defaults("precondition"), Plan.defaults("ramp")
    ramp.cycles = cycles
    rubber = specimen_rubber(seed)
    rows = virtual_ramp_steps(
        lambda q: curve(b, q), [("precondition", pre), ("test", ramp)], seed, rubber
    )
    with RunWriter(tmp_path / f"s{seed}", "ramp", design=Design().to_dict()) as w:
        for row in rows:
            w.step(row)
    return w.path, rubber, rows


def test_the_fits_law_reads_the_twins_history_back():
    """The law driven through the steps' readings and durations (the fit's reconstruction of
    the chamber pressure) gives the twin's angles within the vision noise; reading the same
    steps at their measured pressure (the elastic model) is off by the softening."""
    from rig.fit_coverage import specimen_rubber, virtual_ramp_steps
    from rig.plans import Plan
    from simulator.rubber import effective_pressures

    rubber = specimen_rubber(3)
    plans = [("precondition", Plan.defaults("precondition")), ("test", Plan.defaults("ramp"))]
    rows = virtual_ramp_steps(lambda q: curve(TRUE_B, q), plans, 3, rubber)
    durations = np.diff([0.0] + [r["t_end_s"] for r in rows])
    peff = effective_pressures([(d, r["calibrator_kPa"]) for d, r in zip(durations, rows)], rubber)
    measured = np.array([r["angle_deg"] for r in rows])
    law = np.array([curve(TRUE_B, q) for q in peff])
    elastic = np.array([curve(TRUE_B, r["calibrator_kPa"]) for r in rows])
    assert np.sqrt(np.mean((law - measured) ** 2)) < 0.15  # the twin's noise is 0.1 deg
    assert np.sqrt(np.mean((elastic - measured) ** 2)) > 5 * 0.15


def test_law_fit_covers_over_twenty_virtual_specimens(tmp_path):
    """Coverage counted, not assumed: 20 specimens, b drawn within its tolerance and the
    rubber from its batch; the 95 % interval holds the truth in at least 18 and every value
    is within 3 %. The elastic fit of the conditioned cycles on the same runs is biased low on
    every one (what the law is for)."""
    from rig.fit_runs import observations_from_runs
    from rig.specimen import draw_specimen

    covered, errors, elastic_errors = 0, [], []
    for seed in range(100, 120):
        b = draw_specimen(Design(), seed).changes.get("b_mm", Design().b_mm)
        path, _, _ = virtual_run(tmp_path, seed, b)
        obs, _, notes = observations_from_runs([path])
        assert obs.history and "through the rubber law" in notes[-1]
        res = fit_specimen(Design(), obs, ["b_mm"], response=stand_in)
        fp = res.params["b_mm"]
        assert res.model == "elastic + rubber law" and fp.ci95, fp.why_not
        covered += fp.ci95[0] <= b <= fp.ci95[1]
        errors.append(100 * (fp.value - b) / b)
        el_obs, _, _ = observations_from_runs([path], rubber_law=False)
        el = fit_specimen(Design(), el_obs, ["b_mm"], response=stand_in)
        elastic_errors.append(100 * (el.params["b_mm"].value - b) / b)
    assert covered >= 18, (covered, errors)
    assert max(abs(e) for e in errors) < 3.0, errors
    # the softening read as a narrower beam: low on every specimen, and by far more
    assert all(e < 0 for e in elastic_errors), elastic_errors
    assert np.mean(np.abs(errors)) < 0.25 * np.mean(np.abs(elastic_errors)), (
        errors,
        elastic_errors,
    )


def test_the_law_fit_reports_its_rubber_and_carries_the_creep(tmp_path):
    """The fitted Mullins softening and play come out near the specimen's; the creep is the
    material's, and its stated uncertainty is a term of the interval (not silently fixed)."""
    from rig.fit_runs import observations_from_runs
    from simulator.fit_law import CREEP_U95

    path, rubber, _ = virtual_run(tmp_path, 7)
    obs, _, _ = observations_from_runs([path])
    res = fit_specimen(Design(), obs, ["b_mm"], response=stand_in)
    fitted = res.rubber["fitted"]
    assert abs(fitted["mullins_max"]["value"] - rubber.mullins_max) < 0.02
    assert abs(fitted["play_kPa"]["value"] - rubber.play_kPa) < 0.1
    assert res.rubber["fixed"]["creep_fraction"]["u95"] == pytest.approx(CREEP_U95)
    fp = res.params["b_mm"]
    (view, shift), (shape_view, shape_shift) = fp.view_shifts.items()
    assert view.startswith("creep_fraction") and abs(shift) > 0
    assert shape_view.startswith("the law's shape fitted too")
    assert fp.discrepancy_half == pytest.approx(abs(shift) + abs(shape_shift))
    assert fp.sampling_half > 0
    assert "mullins_max" not in res.design and "b_mm" in res.design
    rows = [r for r in res.residuals if r["model"] is not None]
    assert len(rows) == len(obs.angle)
    assert all(r["effective_pressure_kPa"] >= 0 for r in rows)
    assert not res.lack_of_fit["systematic"], res.lack_of_fit


def test_a_law_of_the_wrong_shape_widens_the_interval_by_what_it_costs(tmp_path):
    """A specimen whose rubber softens cyclically at half the material's rate (a shape the
    fit holds fixed): the fit is off, and the shape view (the shift fitting the law's
    shape too would make) points back at the truth and keeps it inside the interval."""
    import dataclasses

    from rig.fit_coverage import virtual_ramp_steps
    from rig.fit_runs import observations_from_runs
    from rig.plans import Plan
    from rig.runs import RunWriter
    from simulator.rubber import RubberParams

    odd = dataclasses.replace(RubberParams(), cyclic_max=0.015, creep_tau_s=6.0)
    plans = [("precondition", Plan.defaults("precondition")), ("test", Plan.defaults("ramp"))]
    plans[1][1].cycles = 3
    rows = virtual_ramp_steps(lambda q: curve(TRUE_B, q), plans, 9, odd)
    with RunWriter(tmp_path, "ramp", design=Design().to_dict()) as w:
        for row in rows:
            w.step(row)
    obs, _, _ = observations_from_runs([w.path])
    fp = fit_specimen(Design(), obs, ["b_mm"], response=stand_in).params["b_mm"]
    error = fp.value - TRUE_B
    shape = next(v for k, v in fp.view_shifts.items() if k.startswith("the law's shape"))
    assert abs(error) > 0.003, error  # the wrong shape shows in the value
    assert shape * error < 0 and abs(shape) > 0.5 * abs(error), (shape, error)
    assert fp.ci95[0] <= TRUE_B <= fp.ci95[1]


def test_a_run_without_precondition_keeps_the_elastic_reading(tmp_path):
    """The law starts from virgin rubber: a run without its first loading is read as before
    (conditioned cycles, reference views), and asking for the law on it still can."""
    import pandas as pd

    from rig.fit_runs import observations_from_runs

    path, _, _ = virtual_run(tmp_path, 5)
    st = pd.read_csv(path / "steps.csv")
    st["phase"] = "test"
    st.to_csv(path / "steps.csv", index=False)
    obs, _, notes = observations_from_runs([path])
    assert not obs.history and obs.reference and "through the rubber law" not in notes[-1]
    forced, _, _ = observations_from_runs([path], rubber_law=True)
    assert forced.history and len(forced.angle) > len(obs.angle)


def test_a_precondition_run_and_a_ramp_run_are_one_history(tmp_path):
    """The lab's protocol writes the precondition and the ramp as two runs: the law reads
    them as one history in the order they were started (the rest between them a Rest), so
    the ramp's cycles are softened by the precondition before them; the fit recovers b as
    from the single run. The elastic reading refuses the precondition run, as before."""
    from rig.errors import BadInput
    from rig.fit_runs import observations_from_runs
    from rig.runs import RunWriter
    from simulator.rubber import Rest

    one, _, rows = virtual_run(tmp_path, 11)
    dirs = []
    for kind, phase in (("precondition", "precondition"), ("ramp", "test")):
        with RunWriter(tmp_path / kind, kind, design=Design().to_dict()) as w:
            for row in rows:
                if row["phase"] == phase:
                    w.step(row)
        dirs.append(w.path)
    obs, _, notes = observations_from_runs(dirs[::-1])  # the order given does not matter
    (entries,) = obs.history.values()
    assert sum(isinstance(e, Rest) for e in entries) == 1 and "rest" in notes[-1]
    assert [e[0].split(" step")[0] for e in entries if isinstance(e, tuple)][0].startswith(
        "precondition"
    )
    split = fit_specimen(Design(), obs, ["b_mm"], response=stand_in).params["b_mm"]
    whole_obs, _, _ = observations_from_runs([one])
    whole = fit_specimen(Design(), whole_obs, ["b_mm"], response=stand_in).params["b_mm"]
    assert split.ci95[0] <= TRUE_B <= split.ci95[1]
    assert split.value == pytest.approx(whole.value, rel=2e-3)
    with pytest.raises(BadInput, match="precondition run"):
        observations_from_runs(dirs, rubber_law=False)


@pytest.mark.slow
def test_law_fit_on_the_fe_model_recovers_b_of_a_coarse_specimen():
    """One coarse FE specimen through the bench's own pipeline (precondition and three test
    cycles to 25 kPa): the law fit's interval holds the truth, the value is within 3 %.
    (At a 15 kPa peak the coarse actuator's angle hardly depends on b_mm and the fit
    rightly refuses an interval wider than half its bounds.)"""
    from rig.fit_coverage import coverage_study

    law = coverage_study(1, ["b_mm"], workers=1, coarse=True, seed=101)
    (r,) = law["results"]
    b = r["params"]["b_mm"]
    assert r["model"] == "elastic + rubber law" and b["ci95"], b["why_not"]
    assert b["covers"] and abs(b["error_pct"]) < 3.0, b
    assert math.isfinite(law["wall_s"]) and r["rubber_fit"]["mullins_max"] > 0
