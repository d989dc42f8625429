"""The whole actuator in 3-D, linear (small pressure), coarse: the tip angle per kPa.

Half the actuator by its mirror plane x = 0 (through the middle of the NPR half and of
the PPR half), all n rows of cells on the tube, the geometry of simulator.continuum.ring
(bonded interface at R, tube inside, lattice outside). Bottom face (z = 0) clamped; top
face (z = L) rigid, as the reduced model's caps: u_x = 0, u_y = c, u_z = a + k y, with the
cap's pressure load P pi r_i^2 / 2 on a and no moment on k; the tip angle is k (rad,
linear). Linear elasticity on P2 tetrahedra: the small-pressure tangent, as the ring.
The reduced model's counterpart: solve_path at 0.5 kPa, its angle per kPa.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from simulator.continuum.mesh import _gmsh, _tets_groups
from simulator.continuum.ring import RUBBER_NU, _to_cylinder, inner_facets
from simulator.design import Design
from simulator.geometry import build_lattice

PROBE_KPA = 0.5


@dataclass
class ActuatorResponse:
    angle_deg_per_kPa: float
    dofs: int = 0
    wall_s: float = 0.0
    h_mm: float | None = None


def actuator_mesh(design: Design, h: float):
    d = design
    w, L, g, b, R = d.w_mm, d.L_mm, d.g_mm, d.b_mm, d.R_mm
    lat = build_lattice(d.cell_types(), w, d.l_mm, g, periodic=True)
    period = lat.period
    s0, s1 = 4 * w, 12 * w
    gmsh = _gmsh()
    gmsh.clear()
    gmsh.model.add("actuator")
    occ = gmsh.model.occ
    shapes = []
    for i, j in lat.beams:
        p1, p2 = lat.sz[i].copy(), lat.sz[j].copy()
        p2[0] = p1[0] + (p2[0] - p1[0] + period / 2) % period - period / 2
        for shift in (0.0, period):
            a, c = p1 + [shift, 0], p2 + [shift, 0]
            if max(a[0], c[0]) < s0 - w or min(a[0], c[0]) > s1 + w:
                continue
            ln = math.hypot(*(c - a))
            rect = occ.addRectangle(0.0, -b / 2, 0.0, ln, b)
            occ.rotate([(2, rect)], 0, 0, 0, 0, 0, 1, math.atan2(c[1] - a[1], c[0] - a[0]))
            occ.translate([(2, rect)], a[0], a[1], 0)
            shapes.append((2, rect))
            for x, y in (a, c):
                shapes.append((2, occ.addDisk(x, y, 0.0, b / 2, b / 2)))
    tube = occ.addBox(s0, 0.0, R - d.T_mm, s1 - s0, L, d.T_mm)
    fused, _ = occ.fuse(shapes[:1], shapes[1:])
    box = occ.addRectangle(s0, 0.0, 0.0, s1 - s0, L)
    lat2d, _ = occ.intersect(fused, [(2, box)])
    lat_vols = [e for e in occ.extrude(lat2d, 0, 0, d.t_mm) if e[0] == 3]
    occ.translate(lat_vols, 0, 0, R)
    _, out_map = occ.fragment([(3, tube)], lat_vols)
    occ.synchronize()
    tube_vols = [e[1] for e in out_map[0]]
    lattice_vols = sorted({e[1] for m in out_map[1:] for e in m})
    pts, tets, group = _tets_groups(gmsh, h, {"lattice": lattice_vols, "tube": tube_vols})
    return _to_cylinder(pts, R), tets, group == 0


def continuum_actuator(design: Design, h: float, progress=None) -> ActuatorResponse:
    from skfem import (
        Basis,
        ElementTetP2,
        ElementVector,
        FacetBasis,
        LinearForm,
        MeshTet,
        asm,
    )
    from skfem.helpers import dot

    from simulator.continuum.elastic import bonded_stiffness

    t0 = time.perf_counter()
    d = design
    p, c, is_lat = actuator_mesh(d, h)
    if progress:
        progress(
            f"actuator h = {h:g} mm: meshed, {c.shape[1]} tets ({time.perf_counter() - t0:.0f} s)"
        )
    mesh = MeshTet(np.ascontiguousarray(p), np.ascontiguousarray(c))
    e = ElementVector(ElementTetP2())
    basis = Basis(mesh, e)

    K = bonded_stiffness(mesh, e, is_lat, d, RUBBER_NU)
    r_i = d.R_mm - d.T_mm
    P = 1e-3
    inner = inner_facets(mesh, r_i, 0.02 * d.T_mm)

    @LinearForm
    def pressure(v, w):
        return -P * dot(w.n, v)

    f = asm(pressure, FacetBasis(mesh, e, facets=inner))
    tol = 1e-6
    xsym = basis.get_dofs(lambda x: np.abs(x[0]) < tol).all("u^1")
    bottom = basis.get_dofs(lambda x: np.abs(x[2]) < tol).all()
    top = lambda x: np.abs(x[2] - d.L_mm) < tol  # noqa: E731
    tx = basis.get_dofs(top).all("u^1")
    ty = basis.get_dofs(top).all("u^2")
    tz = basis.get_dofs(top).all("u^3")
    n = basis.N
    held = np.zeros(n, bool)
    held[np.concatenate([xsym, bottom, tx])] = True
    slave = np.zeros(n, bool)
    slave[np.concatenate([ty, tz])] = True
    slave &= ~held
    free = np.flatnonzero(~held & ~slave)
    nq = len(free) + 3  # + a (u_z), k (rotation), c (u_y)
    sy = np.intersect1d(ty, np.flatnonzero(slave))
    sz_ = np.intersect1d(tz, np.flatnonzero(slave))
    y = basis.doflocs[1]
    rows = np.concatenate([free, sz_, sz_, sy])
    cols = np.concatenate(
        [
            np.arange(len(free)),
            np.full(len(sz_), nq - 3),
            np.full(len(sz_), nq - 2),
            np.full(len(sy), nq - 1),
        ]
    )
    vals = np.concatenate([np.ones(len(free)), np.ones(len(sz_)), y[sz_], np.ones(len(sy))])
    T = sp.csr_matrix((vals, (rows, cols)), shape=(n, nq))
    Kq = (T.T @ K @ T).tocsc()
    fq = T.T @ f
    fq[nq - 3] += P * math.pi * r_i**2 / 2
    if progress:
        progress(f"actuator h = {h:g} mm: {n} dofs, factorising ({time.perf_counter() - t0:.0f} s)")
    q = spla.splu(Kq).solve(fq)
    return ActuatorResponse(
        math.degrees(abs(q[nq - 2])), dofs=n, wall_s=time.perf_counter() - t0, h_mm=h
    )


def reduced_actuator(design: Design) -> float:
    """The reduced model's tip angle per kPa at PROBE_KPA."""
    from simulator.path import solve_path

    res = solve_path(design, [0.0, PROBE_KPA])
    return res.points[-1].angle_deg / PROBE_KPA
