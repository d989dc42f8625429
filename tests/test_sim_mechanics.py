"""Verification of the mechanics against closed forms (SIMULATOR_NOTES.md)."""

import math

import numpy as np
import pytest

from simulator import Design
from simulator import mechanics as mech
from simulator.geometry import build_model
from simulator.solver import Problem, continuation
from simulator.verify import (
    MATTIASSON,
    arc_tip,
    cantilever_model,
    cylinder_axial_stretch,
    cylinder_pressure,
    effective_poisson,
    gibson_ashby_poisson,
    tube_model,
)


def _exp_map_correction(pb, g, v):
    """FD of the spatial gradient along a spin differs from K v by -1/2 g_w x v_w per node."""
    full_g = np.zeros(pb.nfull)
    full_g[pb.free] = g
    full_v = np.zeros(pb.nfull)
    full_v[pb.free] = v
    c = np.zeros((pb.N, 6))
    c[:, 3:] = 0.5 * np.cross(full_g.reshape(-1, 6)[:, 3:], full_v.reshape(-1, 6)[:, 3:])
    return c.ravel()[pb.free]


def test_consistent_tangent_of_the_actuator_against_finite_differences():
    m = build_model(Design(), nsub=1)
    pb = Problem(m)
    rng = np.random.default_rng(1)
    s = pb.apply(pb.reference(), rng.normal(size=pb.nred) * 0.05)
    load = 20.0
    g, K = pb.assemble(s, load)
    v = rng.normal(size=pb.nred)
    h = 1e-6
    # gradient against the energy
    de = (pb.energy(pb.apply(s, v, h), load) - pb.energy(pb.apply(s, v, -h), load)) / (2 * h)
    assert de == pytest.approx(g @ v, rel=1e-6)
    # tangent against the gradient (symmetric Hessian of the pulled-back potential)
    gp, _ = pb.assemble(pb.apply(s, v, h), load, with_hessian=False)
    gm, _ = pb.assemble(pb.apply(s, v, -h), load, with_hessian=False)
    fd = (gp - gm) / (2 * h) + _exp_map_correction(pb, g, v)
    Kv = K @ v
    assert np.linalg.norm(fd - Kv) / np.linalg.norm(Kv) < 1e-6
    # and the second derivative of the energy along v
    h2 = 1e-4
    e0 = pb.energy(s, load)
    d2 = pb.energy(pb.apply(s, v, h2), load) - 2 * e0 + pb.energy(pb.apply(s, v, -h2), load)
    assert d2 / h2**2 == pytest.approx(v @ Kv, rel=1e-4)
    assert abs(K - K.T).max() < 1e-8 * abs(K).max()


def test_hinge_gradient_against_finite_differences():
    rng = np.random.default_rng(2)
    x = [rng.normal(size=(5, 3)) for _ in range(4)]
    p = {"k": np.full(5, 0.7), "theta0": np.full(5, 0.1)}
    g = mech.hinge_grad(*x, p)
    h = 1e-6
    for j in range(12):
        a, b = divmod(j, 3)
        xp = [y.copy() for y in x]
        xm = [y.copy() for y in x]
        xp[a][:, b] += h
        xm[a][:, b] -= h
        fd = (mech.hinge_energy(*xp, p) - mech.hinge_energy(*xm, p)) / (2 * h)
        assert np.allclose(fd, g[:, j], rtol=1e-5, atol=1e-8)


def test_large_deflection_cantilever_matches_mattiasson_within_1_percent():
    nel, L = 20, 100.0
    m = cantilever_model(nel, L)
    EI = m.EIz[0]
    f = np.zeros(6 * len(m.X))
    f[6 * nel + 1] = EI / L**2  # load parameter = P L^2 / EI, dead load along +y
    pb = Problem(m, f_dead=f, pressure_per_load=0.0)
    run = continuation(pb, list(MATTIASSON), limit_check=False)
    assert run.converged
    for lam, s in run.states:
        u_ref, w_ref, rot_ref = MATTIASSON[lam]
        tip = s.x[nel]
        u, w = (L - tip[0]) / L, tip[1] / L
        rot = math.atan2(s.R[nel][1, 0], s.R[nel][0, 0])
        assert u == pytest.approx(u_ref, rel=0.01)
        assert w == pytest.approx(w_ref, rel=0.01)
        assert rot == pytest.approx(rot_ref, rel=0.01)


def test_pure_end_moment_rolls_the_beam_into_an_arc():
    nel, L = 32, 100.0
    m = cantilever_model(nel, L)
    EI = m.EIz[0]
    held = np.zeros(6 * len(m.X), bool)
    held[6 * nel + 3 : 6 * nel + 6] = True  # tip rotation prescribed, tip translation free
    pb = Problem(m, held_dofs=held)
    s = pb.reference()
    for phi in np.linspace(0, 1.5 * math.pi, 13)[1:]:
        s.R[nel] = mech.rotvec_to_matrix(np.array([0.0, 0.0, phi]))
        s, ok, _, msg = pb.newton(s, 0.0, maxit=30)
        assert ok, msg
    u_ref, w_ref = arc_tip(phi)
    tip = s.x[nel]
    assert (L - tip[0]) / L == pytest.approx(u_ref, abs=0.01 * w_ref)
    assert tip[1] / L == pytest.approx(w_ref, rel=0.01)
    M = pb.reaction(s, 0.0, np.array([6 * nel + 5]))[0]
    assert M == pytest.approx(EI * phi / L, rel=0.01)


def _patch_forces(F2):
    """Nodal forces of a unit-square membrane patch (8 triangles) under x = F X."""
    g = np.linspace(0, 1, 3)
    P, Q = np.meshgrid(g, g)
    X = np.column_stack([P.ravel(), Q.ravel(), np.zeros(9)])
    idx = np.arange(9).reshape(3, 3)
    tris = []
    for j in range(2):
        for k in range(2):
            a, b, c, d = idx[j, k], idx[j, k + 1], idx[j + 1, k], idx[j + 1, k + 1]
            tris += [(a, b, d), (a, d, c)]
    tris = np.array(tris)
    Dinv, A0 = mech.membrane_setup(X, tris)
    p = {"Dinv": Dinv, "A0": A0, "muT": np.full(len(tris), 0.1)}
    x = X @ np.diag([F2[0], F2[1], 1.0]).T
    g_e = mech.membrane_grad(*(x[tris[:, i]] for i in range(3)), p)
    f = np.zeros((9, 3))
    for i in range(3):
        np.add.at(f, tris[:, i], g_e[:, 3 * i : 3 * i + 3])
    return X, f


@pytest.mark.parametrize(
    "case, lam2, closed",
    [
        ("uniaxial", lambda l: l**-0.5, lambda l: l - l**-2),
        ("pure shear", lambda l: 1.0, lambda l: l - l**-3),
        ("equibiaxial", lambda l: l, lambda l: l - l**-5),
    ],
)
@pytest.mark.parametrize("lam", [1.1, 1.5, 2.5])
def test_membrane_patches_are_exact(case, lam2, closed, lam):
    muT = 0.1
    X, f = _patch_forces((lam, lam2(lam)))
    right = np.abs(X[:, 0] - 1) < 1e-12
    interior = (X[:, 0] > 0) & (X[:, 0] < 1) & (X[:, 1] > 0) & (X[:, 1] < 1)
    assert f[right, 0].sum() == pytest.approx(muT * closed(lam), rel=1e-12)
    assert np.allclose(f[interior], 0, atol=1e-12)
    top = np.abs(X[:, 1] - 1) < 1e-12
    if case == "uniaxial":  # the free sides carry nothing
        assert abs(f[top, 1].sum()) < 1e-12
    if case == "equibiaxial":
        assert f[top, 1].sum() == pytest.approx(muT * closed(lam), rel=1e-12)


def test_closed_end_neo_hookean_cylinder_within_1_percent_to_hoop_stretch_1_2():
    R, mu, T = 15.0, 0.05, 1.5
    m = tube_model(R=R, L=90.0, nc=32, nz=24, mu=mu, T=T)
    pb = Problem(m)
    lams = [1.05, 1.1, 1.2]
    Ps = [cylinder_pressure(lam) * mu * T / R * 1e3 for lam in lams]
    run = continuation(pb, Ps, unit=" kPa")
    assert run.converged, run.reason
    rings = m.info["rings"]
    j = (len(rings) - 1) // 2
    for (P, s), lam in zip(run.states, lams):
        lam1 = np.sqrt((s.x[rings[j]][:, :2] ** 2).sum(axis=1)).mean() / R
        z = [s.x[rings[j + k]][:, 2].mean() for k in (-2, 2)]
        lam2 = (z[1] - z[0]) / (m.X[rings[j + 2]][0, 2] - m.X[rings[j - 2]][0, 2])
        assert cylinder_pressure(lam1) * mu * T / R * 1e3 == pytest.approx(P, rel=0.01)
        assert lam1 == pytest.approx(lam, rel=0.01)
        assert lam2 == pytest.approx(cylinder_axial_stretch(lam), rel=0.01)


def test_free_tube_limit_point_is_reported_not_hidden():
    R, mu, T = 15.0, 0.05, 1.5
    m = tube_model(R=R, L=90.0, nc=16, nz=12, mu=mu, T=T)
    pb = Problem(m)
    run = continuation(pb, [2.0, 6.0], unit=" kPa")
    assert not run.converged
    assert "limit point" in run.reason
    # the closed-end limit is P R / (mu T) = 0.75 (3.75 kPa); the clamped ends stiffen a bit
    assert 3.5 < run.last_load < 4.5
    assert [p for p, _ in run.states] == [2.0]


@pytest.mark.parametrize("kind", ["P", "N"])
def test_flat_patch_poisson_ratio_of_each_cell(kind):
    d = Design()
    nu = effective_poisson(kind, d.w_mm, d.l_mm, d.g_mm, b=0.2)
    ref = gibson_ashby_poisson(kind, d.w_mm, d.l_mm, d.g_mm)
    assert (nu < 0) if kind == "N" else (nu > 0)
    assert nu == pytest.approx(ref, rel=0.2)


def test_a_failed_solve_is_told_apart_from_a_limit_point():
    nel, L = 10, 100.0
    m = cantilever_model(nel, L)
    f = np.zeros(6 * len(m.X))
    f[6 * nel + 1] = m.EIz[0] / L**2
    pb = Problem(m, f_dead=f, pressure_per_load=0.0)
    run = continuation(pb, [1.0, 2.0], maxit=1)  # Newton cannot converge in one iteration
    assert not run.converged and run.states == []
    assert "not a limit point" in run.reason and "limit point near" not in run.reason
