"""Newton's GMRES step on the last LU (simulator/solver.py): the linear solver, the
gradient's reduction without T, and the converged state against full Newton."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from simulator import Design, solve_path, solver
from simulator.geometry import build_model
from simulator.solver import Problem, _gmres, continuation


def _spd(n, seed):
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=0.05, random_state=rng)
    return (A @ A.T + sp.identity(n) * 2.0).tocsc(), rng


def test_gmres_reaches_the_tolerance_with_a_stale_preconditioner():
    A, rng = _spd(200, 0)
    # the LU of a neighbouring matrix, as Newton's from the last load step
    B = (A + 0.2 * sp.diags(rng.uniform(0, 1, 200))).tocsc()
    lu = spla.splu(B)
    b = rng.normal(size=200)
    x, k = _gmres(lambda v: A @ v, lu.solve, b, 1e-10, 40)
    assert x is not None and k > 1
    assert np.linalg.norm(A @ x - b) <= 1e-9 * np.linalg.norm(b)


def test_gmres_gives_up_when_the_products_do_not_suffice():
    A, rng = _spd(200, 1)
    b = rng.normal(size=200)
    x, k = _gmres(lambda v: A @ v, lambda r: r, b, 1e-12, 3)  # no preconditioner
    assert x is None and k == 3
    x0, k0 = _gmres(lambda v: A @ v, lambda r: r, np.zeros(200), 1e-3, 3)
    assert k0 == 0 and not x0.any()


def test_gradient_reduction_without_T_equals_T_transpose():
    pb = Problem(build_model(Design(n=8), nsub=1))
    run = continuation(pb, [0, 5], dp0=5.0)
    # off equilibrium (spins of the cap's master included), so that the sums matter
    dq = np.random.default_rng(2).normal(size=pb.nred) * 1e-3
    s = pb.apply(run.last_state, dq)
    gfull, _ = pb._full(s, 5.0, with_hessian=False)
    T, _ = pb._transform(s, gfull)
    ref = T.T @ gfull
    assert np.max(np.abs(pb._reduce(s, gfull) - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_reused_lu_converges_to_the_full_newton_state(monkeypatch):
    """The GMRES steps change the iterations, not the equilibrium: with no products
    allowed every step is a full Newton step (an assembled tangent, a fresh LU)."""
    d = Design()
    fast = solve_path(d, [0, 5, 15])
    monkeypatch.setattr(solver, "KRYLOV_MAXIT", 0)
    full = solve_path(d, [0, 5, 15])
    assert fast.converged and full.converged
    for a, b in zip(fast.points, full.points):
        # the Newton tolerance (1e-6 of the load's scale) moves the angle by ~1e-5 deg
        assert a.angle_deg == pytest.approx(b.angle_deg, abs=1e-3)
        assert a.volume_mm3 == pytest.approx(b.volume_mm3, rel=1e-7)
