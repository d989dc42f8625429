"""The sweep's warm start (simulator/sweep.py, "warm start"): designs of one n solved in a
chain, each from its neighbour in E. Real solves on a coarse actuator (Design(m=8, n=4),
about 0.4 s a path); no timing is asserted (speed lives in `softbend bench sim`)."""

from __future__ import annotations

import numpy as np
import pytest

import simulator.sweep as sw
from simulator import Design

BASE = {"m": 8}
PRESSURES = [5.0, 10.0, 20.0]  # the coarse design E 8-12 MPa reaches 20 kPa
E_VALUES = [8.0, 10.0, 12.0, 14.0]
TOL_DEG = 0.01


def _by_design(rows):
    out = {}
    for r in rows:
        out[(int(r["n"]), float(r["E_MPa"]), float(r["pressure_kPa"]))] = r
    return out


def _sweep(tmp_path, name, warm, params=None, pressures=PRESSURES, **kw):
    params = params or sw.grid_params([4], E_VALUES, base=BASE)
    s = sw.run_sweep(
        params,
        pressures,
        tmp_path / name,
        workers=kw.pop("workers", 1),
        progress=False,
        plots=False,
        warm_start=warm,
        **kw,
    )
    return s, _by_design(sw.read_rows(s.csv_path))


def _same_answers(a, b, tol=TOL_DEG):
    assert set(a) == set(b)
    for k in a:
        ra, rb = a[k], b[k]
        for c in ("converged", "path_converged", "last_converged_kPa"):
            assert ra[c] == rb[c], (k, c)
        if ra["angle_deg"] or rb["angle_deg"]:
            assert abs(float(ra["angle_deg"]) - float(rb["angle_deg"])) <= tol, k


def test_warm_start_gives_the_angles_and_reach_of_full_continuation(tmp_path):
    s_path, path = _sweep(tmp_path, "path", warm=False)
    s_warm, warm = _sweep(tmp_path, "warm", warm=True)
    _same_answers(path, warm)
    assert s_path.starts == {}  # without the warm start: one full path per design, as before
    assert s_warm.starts == {"4/8": "path", "4/10": "warm", "4/12": "warm", "4/14": "warm"}
    assert s_warm.to_dict()["designs_warm"] == 3
    # the chain's first design is the full continuation itself: the same row
    for p in PRESSURES:
        a, b = path[(4, 8.0, p)], warm[(4, 8.0, p)]
        assert {k: v for k, v in a.items() if k != "wall_s"} == {
            k: v for k, v in b.items() if k != "wall_s"
        }
    # a warm-started design counts its own Newton iterations (fewer, and not zero)
    for E in E_VALUES[1:]:
        its_warm, its_path = (
            int(warm[(4, E, 5.0)]["newton_iterations"]),
            int(path[(4, E, 5.0)]["newton_iterations"]),
        )
        assert 0 < its_warm < its_path


def test_two_workers_report_every_design_of_every_chain(tmp_path, monkeypatch):
    monkeypatch.setattr(sw, "CHAINS_PER_WORKER", 1)  # 2 chains of 2 designs
    _, one = _sweep(tmp_path, "one", warm=True)
    s, two = _sweep(tmp_path, "two", warm=True, workers=2)
    assert s.designs_run == len(E_VALUES) and s.designs_missing == 0
    _same_answers(one, two)
    assert s.starts == {"4/8": "path", "4/10": "warm", "4/12": "path", "4/14": "warm"}


def test_after_a_limit_point_the_next_design_takes_the_full_continuation(tmp_path):
    # E = 3 MPa stops at a limit point near 17.7 kPa (below 20): its neighbour must not be
    # warm-started from it, and the limit design's rows are solve_path's own
    params = sw.grid_params([4], [3.0, 8.0, 10.0], base=BASE)
    geo = sw.design_geometry(BASE)
    got = list(sw.chain_results(params, PRESSURES, geo))
    assert [start for _, _, start in got] == ["path", "path", "warm"]
    first, second = got[0][1], got[1][1]
    ref_first = sw.evaluate_design(params[0], PRESSURES, sw.real_solve, geo)
    ref_second = sw.evaluate_design(params[1], PRESSURES, sw.real_solve, geo)
    for mine, ref in ((first, ref_first), (second, ref_second)):
        for a, b in zip(mine, ref):
            a = {k: v for k, v in a.items() if k not in ("wall_s", "start")}
            assert a == {k: v for k, v in b.items() if k != "wall_s"}
    assert [r["converged"] for r in first] == [True, True, False]
    assert (first[0]["reason"] or "").startswith("limit point")


def test_a_refused_warm_start_falls_back_and_counts_its_attempt(tmp_path, monkeypatch):
    params = sw.grid_params([4], [8.0, 10.0], base=BASE)
    geo = sw.design_geometry(BASE)
    monkeypatch.setattr(sw, "_positive_definite", lambda pb, s, load: (False, None))
    got = list(sw.chain_results(params, PRESSURES, geo))
    assert [start for _, _, start in got] == ["path", "path"]
    ref = sw.evaluate_design(params[1], PRESSURES, sw.real_solve, geo)
    assert int(got[1][1][0]["newton_iterations"]) > int(ref[0]["newton_iterations"])
    for a, b in zip(got[1][1], ref):
        assert a["angle_deg"] == b["angle_deg"]


def test_a_chained_sweep_resumes_after_an_interruption(tmp_path):
    seen = []

    def stop_after_two(params, rows):
        seen.append(params["E_MPa"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _sweep(tmp_path, "r", warm=True, on_result=stop_after_two)
    assert len(sw.read_rows(tmp_path / "r" / "sweep.csv")) == 2 * len(PRESSURES)
    s, resumed = _sweep(tmp_path, "r", warm=True)
    assert s.designs_skipped == 2 and s.designs_run == len(E_VALUES) - 2
    _, whole = _sweep(tmp_path, "whole", warm=False)
    _same_answers(whole, resumed)


def test_the_shared_problem_is_the_fresh_one():
    d0, d1 = Design(m=8, n=4, E_MPa=8.0), Design(m=8, n=4, E_MPa=11.0)
    p0 = sw._problem_of(d0)
    shared, fresh = sw._problem_like(p0, d0, d1), sw._problem_of(d1)
    assert shared is not p0 and shared.model.EA[0] != p0.model.EA[0]
    rng = np.random.default_rng(1)
    s = fresh.apply(fresh.reference(), 1e-2 * rng.standard_normal(fresh.nred))
    assert shared.energy(s, 10.0) == fresh.energy(s, 10.0)
    ga, Ka = shared.assemble(s, 10.0)
    gf, Kf = fresh.assemble(s, 10.0)
    assert np.array_equal(ga, gf) and abs(Ka - Kf).max() == 0.0
    # another change than E: built afresh
    other = Design(m=8, n=4, E_MPa=11.0, b_mm=1.4)
    assert sw._problem_like(p0, d0, other).model.beam_b[0] == 1.4


def test_chains_cover_every_design_once_grouped_by_n_with_E_increasing():
    params = sw.grid_params(sw.FIG6_N, sw.FIG6_E_MPA)
    chains = sw.make_chains(params, 12)
    flat = [p for c in chains for p in c]
    assert sorted((p["n"], p["E_MPa"]) for p in flat) == sorted(
        (p["n"], p["E_MPa"]) for p in params
    )
    assert len(chains) == 14
    for c in chains:
        assert len({p["n"] for p in c}) == 1
        assert [p["E_MPa"] for p in c] == sorted(p["E_MPa"] for p in c)
    assert (chains[0][0]["n"], chains[0][0]["E_MPa"]) == (6, 4.0)  # the limit point first
    given = sw.make_chains(params, 12, given=True)
    assert given[0][0] is params[0]


def test_a_chained_sweep_under_a_time_budget_keeps_what_finished(tmp_path):
    s, rows = _sweep(tmp_path, "b", warm=True, workers=2, time_budget_s=0.5)
    finished = {(k[0], k[1]) for k in rows}
    assert s.designs_missing == len(E_VALUES) - len(finished)
    assert len(rows) == len(finished) * len(PRESSURES)  # whole designs only
    s2, resumed = _sweep(tmp_path, "b", warm=True, workers=2)
    assert s2.designs_skipped == len(finished) and s2.designs_missing == 0
    _, whole = _sweep(tmp_path, "whole", warm=False)
    _same_answers(whole, resumed)
