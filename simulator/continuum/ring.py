"""A ring of cells on its tube segment under pressure: continuum against the reduced model.

The ring is a slice of a long actuator away from its caps: periodic along the axis, so
the cross-sections stay plane and may rotate (the actuator bends). With the lattice's
mirror symmetries it reduces to half a ring (cells 4..11 of 16: four NPR, four PPR,
between the mirror plane x = 0 through the middle of either half) and half a cell
length (z in [0, l/2], mirror planes at the bar ends z = 0 and the cells' middle z = l/2):

    x = 0: u_x = 0;   z = 0: u_z = 0;   z = l/2: u_z = a + k y  (plane, rotating)
    axial resultant on z = l/2: the cap's pressure load P pi r_i^2 / 2; moment about x: 0

Outputs per kPa (linear: the small-pressure tangent of both models; the reduced model is
solved at 0.5 kPa): the mean axial strain eps0 = a / (l/2), the curvature kappa =
k / (l/2) (1/mm; the actuator's bending angle per length) and the axial strain of each
half at radius R, eps0 +- kappa R (y > 0 is the NPR middle).

Geometry (a stated choice: the reduced model puts tube and lattice on one surface of
radius R and cannot say which): the bonded interface at R, the tube inside it
(r in [R - T, R], pressure on r = R - T), the lattice outside (r in [R, R + t]); the
cells are drawn in the unrolled (s, z) frame at R and mapped to the cylinder, so the
struts widen with r by r / R. Materials: cells linear elastic (E, nu); rubber linear
with the tube's shear modulus mu and nu = 0.49 (nearly incompressible; P2 tetrahedra
lock little at 0.49; a choice, stated).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from simulator.continuum.mesh import _gmsh, _tets_groups
from simulator.design import Design
from simulator.geometry import build_lattice

RUBBER_NU = 0.49
PROBE_KPA = 0.5  # the reduced model's small pressure for its tangent response


@dataclass
class RingResponse:
    eps0_per_kPa: float
    kappa_per_kPa: float  # 1/mm per kPa
    R: float
    dofs: int = 0
    wall_s: float = 0.0
    h_mm: float | None = None

    def quantities(self) -> dict[str, float]:
        return {
            "eps_axial_NPR_per_kPa": self.eps0_per_kPa + self.kappa_per_kPa * self.R,
            "eps_axial_PPR_per_kPa": self.eps0_per_kPa - self.kappa_per_kPa * self.R,
            "curvature_per_m_per_kPa": 1000.0 * self.kappa_per_kPa,
        }


def ring_mesh(design: Design, h: float, lattice: bool = True, interface_offset_mm: float = 0.0):
    """Tetrahedra of the half ring in unrolled (s, z, r), mapped to the cylinder.

    Returns points (3, N) in x, y, z mm, tets (4, ne), and (ne,) bool: is lattice.
    lattice=False: the bare tube (a check against the thick-walled cylinder).
    interface_offset_mm: the bonded interface at R + offset (default 0: at R; T/2 puts the
    tube's mid-surface at R, the lattice outside it); s stays the arc length at R."""
    d = design
    w, l, g, b, R = d.w_mm, d.l_mm, d.g_mm, d.b_mm, d.R_mm
    Ri = R + interface_offset_mm
    lat = build_lattice([d.cell_types()[0]], w, l, g, periodic=True)
    period = lat.period
    s0, s1 = 4 * w, 12 * w  # mirror planes: middle of the NPR half, middle of the PPR half
    gmsh = _gmsh()
    gmsh.clear()
    gmsh.model.add("ring")
    occ = gmsh.model.occ
    shapes = []
    for i, j in lat.beams if lattice else []:
        p1, p2 = lat.sz[i].copy(), lat.sz[j].copy()
        ds = (p2[0] - p1[0] + period / 2) % period - period / 2  # the short way round
        p2[0] = p1[0] + ds
        for shift in (0.0, period):  # near the box: this copy or the next round
            a, c = p1 + [shift, 0], p2 + [shift, 0]
            if max(a[0], c[0]) < s0 - w or min(a[0], c[0]) > s1 + w or min(a[1], c[1]) > l / 2 + b:
                continue
            L = math.hypot(*(c - a))
            rect = occ.addRectangle(0.0, -b / 2, 0.0, L, b)
            occ.rotate([(2, rect)], 0, 0, 0, 0, 0, 1, math.atan2(c[1] - a[1], c[0] - a[0]))
            occ.translate([(2, rect)], a[0], a[1], 0)
            shapes.append((2, rect))
            for x, y in (a, c):
                shapes.append((2, occ.addDisk(x, y, 0.0, b / 2, b / 2)))
    tube = occ.addBox(s0, 0.0, Ri - d.T_mm, s1 - s0, l / 2, d.T_mm)
    if not lattice:
        occ.synchronize()
        pts, tets, group = _tets_groups(gmsh, h, {"tube": [tube]})
        return _to_cylinder(pts, R), tets, np.zeros(tets.shape[1], bool)
    fused, _ = occ.fuse(shapes[:1], shapes[1:])
    box = occ.addRectangle(s0, 0.0, 0.0, s1 - s0, l / 2)
    lat2d, _ = occ.intersect(fused, [(2, box)])
    lat3d = occ.extrude(lat2d, 0, 0, d.t_mm)
    lat_vols = [e for e in lat3d if e[0] == 3]
    occ.translate(lat_vols, 0, 0, Ri)
    out, out_map = occ.fragment([(3, tube)], lat_vols)
    occ.synchronize()
    tube_vols = [e[1] for e in out_map[0]]
    lattice_vols = sorted({e[1] for m in out_map[1:] for e in m})
    pts, tets, group = _tets_groups(gmsh, h, {"lattice": lattice_vols, "tube": tube_vols})
    return _to_cylinder(pts, R), tets, group == 0


def inner_facets(mesh, r_i: float, tol: float) -> np.ndarray:
    """Boundary facets whose three vertices lie on the radius r_i (by vertices, not by the
    facet's midpoint: a flat facet's midpoint lies inside the cylinder by its sagitta)."""
    f = mesh.boundary_facets()
    xy = mesh.p[:2, mesh.facets[:, f]]  # (2, 3, nf)
    r = np.sqrt(xy[0] ** 2 + xy[1] ** 2)
    return f[np.all(np.abs(r - r_i) < tol, axis=0)]


def _to_cylinder(pts: np.ndarray, R: float) -> np.ndarray:
    """Unrolled (s, z, r) to x, y, z: the arc length s is measured at radius R."""
    s, z, r = pts
    th = s / R
    return np.vstack([r * np.cos(th), r * np.sin(th), z])


def continuum_ring(
    design: Design,
    h: float,
    rubber_nu: float = RUBBER_NU,
    lattice: bool = True,
    interface_offset_mm: float = 0.0,
) -> RingResponse:
    """The half ring in 3-D (linear elasticity, P2 tetrahedra), per kPa."""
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
    p, c, is_lat = ring_mesh(d, h, lattice, interface_offset_mm)
    mesh = MeshTet(np.ascontiguousarray(p), np.ascontiguousarray(c))
    e = ElementVector(ElementTetP2())
    basis = Basis(mesh, e)

    K = bonded_stiffness(mesh, e, is_lat, d, rubber_nu)
    r_i = d.R_mm + interface_offset_mm - d.T_mm
    P = 1e-3  # 1 kPa in MPa
    inner = inner_facets(mesh, r_i, 0.02 * d.T_mm)
    fb = FacetBasis(mesh, e, facets=inner)

    @LinearForm
    def pressure(v, w):
        return -P * dot(w.n, v)  # traction -P n on the solid (n: its outward normal)

    f = asm(pressure, fb)
    tol = 1e-6
    l2 = d.l_mm / 2
    xsym = basis.get_dofs(lambda x: np.abs(x[0]) < tol).all("u^1")
    z0 = basis.get_dofs(lambda x: np.abs(x[2]) < tol).all("u^3")
    zt = basis.get_dofs(lambda x: np.abs(x[2] - l2) < tol).all("u^3")
    y_any = basis.get_dofs(lambda x: np.abs(x[2]) < tol).all("u^2")[:1]  # the y translation
    n = basis.N
    held = np.zeros(n, bool)
    held[np.concatenate([xsym, z0, y_any])] = True
    slave = np.zeros(n, bool)
    slave[zt] = True
    slave &= ~held
    free = np.flatnonzero(~held & ~slave)
    sl = np.flatnonzero(slave)
    nq = len(free) + 2
    y = basis.doflocs[1]
    rows = np.concatenate([free, sl, sl])
    cols = np.concatenate(
        [np.arange(len(free)), np.full(len(sl), nq - 2), np.full(len(sl), nq - 1)]
    )
    vals = np.concatenate([np.ones(len(free)), np.ones(len(sl)), y[sl]])
    T = sp.csr_matrix((vals, (rows, cols)), shape=(n, nq))
    Kq = (T.T @ K @ T).tocsc()
    fq = T.T @ f
    fq[nq - 2] += P * math.pi * r_i**2 / 2  # the cap's load on the half section
    q = spla.splu(Kq).solve(fq)
    a, k = q[-2], q[-1]
    return RingResponse(a / l2, k / l2, d.R_mm, dofs=n, wall_s=time.perf_counter() - t0, h_mm=h)


def reduced_ring(design: Design) -> RingResponse:
    """The reduced model's whole actuator at PROBE_KPA, its middle two cells read as the
    ring: plane fits u_z = a + k y of the bar-end rings j = n/2 - 1 and n/2 + 1."""
    from simulator.path import solve_path

    res = solve_path(design, [0.0, PROBE_KPA])
    m = res.model
    X, x = m.X, res.positions[-1]
    rings = m.info["rings"]
    j = design.n // 2
    fits = []
    for ring in (rings[j - 1], rings[j + 1]):
        A = np.column_stack([np.ones(len(ring)), X[ring, 0], X[ring, 1]])
        fits.append(np.linalg.lstsq(A, x[ring, 2] - X[ring, 2], rcond=None)[0])
    L = 2 * design.l_mm
    da = fits[1][0] - fits[0][0]
    dk = fits[1][2] - fits[0][2]
    return RingResponse(da / L / PROBE_KPA, dk / L / PROBE_KPA, design.R_mm, dofs=res.dofs)
