"""One unit cell stretched around (s) and along (z): continuum against the reduced beams.

Both models get the same boundary conditions, those of a periodic lattice of one cell type
under a macroscopic normal stress (the cell is mirror-symmetric about s = w/2 and z = l/2,
so periodicity reduces to symmetry planes on its box): u_s = 0 on s = 0, u_s = U_s
(uniform) on s = w, u_z = 0 on z = 0, u_z = U_z on z = l, the rest free. The response is
the 2 x 2 stiffness K (F_s, F_z) = K (U_s, U_z), found by two solves; from it

    stretch along z (F_s = 0): nu_zs = -eps_s / eps_z,  E_z = (F_z / (w t)) / eps_z
    stretch around s (F_z = 0): nu_sz = -eps_z / eps_s, E_s = (F_s / (l t)) / eps_s

with eps_s = U_s / w, eps_z = U_z / l: nominal stresses over the cell's gross section.
Linear (small strain): the cells' strains stay below a few per cent in the actuator.

Continuum: linear elasticity on quadratic (P2) tetrahedra (scikit-fem) of the solid of
mesh.cell_mesh. Reduced model: the simulator's own co-rotational beam element
(simulator.mechanics.beam_hessian at the reference state is its linear stiffness), on
the cell of verify.flat_patch_model with walls at half section (the cell owns half of
each wall), in-plane rotations held on the symmetry planes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from simulator import mechanics as mech
from simulator.continuum.mesh import cell_mesh
from simulator.verify import flat_patch_model


@dataclass
class CellResponse:
    """Effective properties of one cell: both directions, from the 2 x 2 stiffness."""

    K: np.ndarray  # (2, 2) N/mm: (F_s, F_z) = K (U_s, U_z)
    w: float
    l: float
    t: float
    dofs: int = 0
    wall_s: float = 0.0
    h_mm: float | None = None

    @property
    def nu_zs(self) -> float:
        """Stretched along z: -eps_s / eps_z."""
        us = -self.K[0, 1] / self.K[0, 0]  # U_s per unit U_z with F_s = 0
        return float(-(us / self.w) / (1.0 / self.l))

    @property
    def nu_sz(self) -> float:
        """Stretched around s: -eps_z / eps_s."""
        uz = -self.K[1, 0] / self.K[1, 1]
        return float(-(uz / self.l) / (1.0 / self.w))

    @property
    def E_z_MPa(self) -> float:
        kzz = self.K[1, 1] - self.K[1, 0] * self.K[0, 1] / self.K[0, 0]
        return float(kzz * self.l / (self.w * self.t))

    @property
    def E_s_MPa(self) -> float:
        kss = self.K[0, 0] - self.K[0, 1] * self.K[1, 0] / self.K[1, 1]
        return float(kss * self.w / (self.l * self.t))

    def quantities(self) -> dict[str, float]:
        return {
            "nu_zs": self.nu_zs,
            "E_z_MPa": self.E_z_MPa,
            "nu_sz": self.nu_sz,
            "E_s_MPa": self.E_s_MPa,
        }


def _two_by_two(K, fixed_zero, master_s, master_z, free_extra=None) -> np.ndarray:
    """Condense a stiffness onto the two macroscopic displacements.

    fixed_zero: DOFs held at 0; master_s / master_z: DOFs that all move by U_s / U_z."""
    n = K.shape[0]
    held = np.zeros(n, bool)
    held[fixed_zero] = True
    held[master_s] = True
    held[master_z] = True
    free = np.flatnonzero(~held)
    Kc = K.tocsr()
    Kff = Kc[free][:, free].tocsc()
    lu = spla.splu(Kff)
    out = np.zeros((2, 2))
    for col, masters in enumerate((master_s, master_z)):
        u = np.zeros(n)
        u[masters] = 1.0
        u[free] = lu.solve(-(Kc[free] @ u))
        f = Kc @ u
        out[0, col] = f[master_s].sum()
        out[1, col] = f[master_z].sum()
    return 0.5 * (out + out.T)  # symmetric to round-off; symmetrised


def continuum_cell(
    kind: str, w: float, l: float, g: float, b: float, t: float, E: float, nu: float, h: float
) -> CellResponse:
    """The cell as a 3-D linear-elastic solid on P2 tetrahedra of size h (mm)."""
    t0 = time.perf_counter()
    p, c = cell_mesh(kind, w, l, g, b, t, h)
    return solid_response(p, c, w, l, t, E, nu, h, t0)


def solid_response(p, c, w, l, t, E, nu, h=None, t0=None) -> CellResponse:
    """The 2 x 2 response of any solid meshed in the cell's box (points (3, N) in s, z, r)."""
    from skfem import Basis, ElementTetP2, ElementVector, MeshTet, asm

    from simulator.continuum.elastic import elasticity_form

    t0 = time.perf_counter() if t0 is None else t0
    elasticity = elasticity_form(E, nu)
    mesh = MeshTet(np.ascontiguousarray(p), np.ascontiguousarray(c))
    basis = Basis(mesh, ElementVector(ElementTetP2()))
    K = asm(elasticity, basis)
    tol = 1e-6 * max(w, l)

    def face(component: str, axis: int, value: float) -> np.ndarray:
        return basis.get_dofs(lambda x: np.abs(x[axis] - value) < tol).all(component)

    s0, sw = face("u^1", 0, 0.0), face("u^1", 0, w)
    z0, zl = face("u^2", 1, 0.0), face("u^2", 1, l)
    # one radial DOF held: the only rigid motion the symmetry planes leave (r translation)
    r_all = basis.get_dofs(lambda x: np.abs(x[0]) < tol).all("u^3")
    K2 = _two_by_two(K, np.concatenate([s0, z0, r_all[:1]]), sw, zl)
    return CellResponse(K2, w, l, t, dofs=basis.N, wall_s=time.perf_counter() - t0, h_mm=h)


def beam_cell(
    kind: str,
    w: float,
    l: float,
    g: float,
    b: float,
    t: float,
    E: float,
    nu: float,
    section=None,
) -> CellResponse:
    """The reduced model's beams on the same cell (one element per strut, as its default).

    section: optional callable (model) -> None that changes the beams' properties in place
    (a correction, see simulator.continuum.correction); None is the reduced model as is."""
    model = flat_patch_model(kind, w, l, g, 1, 1, E=E, b=b, t=t)
    model.beam_kind = np.full(len(model.beams), kind)  # as build_model marks them
    X = model.X  # (s, z, 0); GJ there uses nu = 0.3 (out of plane: unused in this planar case)
    on_s0 = np.abs(X[:, 0]) < 1e-9
    on_sw = np.abs(X[:, 0] - w) < 1e-9
    wall = (on_s0[model.beams[:, 0]] & on_s0[model.beams[:, 1]]) | (
        on_sw[model.beams[:, 0]] & on_sw[model.beams[:, 1]]
    )
    for name in ("EA", "GJ", "EIy", "EIz"):
        getattr(model, name)[wall] *= 0.5  # the cell owns half of each wall (beam_b: full)
    if section is not None:
        section(model)
    N = len(X)
    x1, x2 = X[model.beams[:, 0]], X[model.beams[:, 1]]
    A = np.broadcast_to(np.eye(3), (N, 3, 3))
    F = model.beam_frame
    p = {
        "l0": model.beam_l0,
        "EA": model.EA,
        "GJ": model.GJ,
        "EIy": model.EIy,
        "EIz": model.EIz,
        "b": model.beam_b,
        "t": model.beam_t,
    }
    _, _, H = mech.beam_hessian(x1, x2, A[model.beams[:, 0]] @ F, A[model.beams[:, 1]] @ F, p)
    # element DOFs ordered x1, x2, w1, w2 (see mechanics.beam_grad); global 6 per node
    e0, e1 = model.beams[:, 0], model.beams[:, 1]
    idx = np.concatenate(
        [6 * e0[:, None] + np.arange(3), 6 * e1[:, None] + np.arange(3)]
        + [6 * e0[:, None] + 3 + np.arange(3), 6 * e1[:, None] + 3 + np.arange(3)],
        axis=1,
    )
    rows = np.repeat(idx, 12, axis=1).ravel()
    cols = np.tile(idx, (1, 12)).ravel()
    K = sp.coo_matrix((H.ravel(), (rows, cols)), shape=(6 * N, 6 * N)).tocsr()
    z0 = np.abs(X[:, 1]) < 1e-9
    zl = np.abs(X[:, 1] - l) < 1e-9
    held = [6 * np.arange(N) + k for k in (2, 3, 4)]  # the planar problem: out of plane held
    boundary = np.flatnonzero(on_s0 | on_sw | z0 | zl)
    held.append(6 * boundary + 5)  # in-plane rotation zero on the symmetry planes
    held.append(6 * np.flatnonzero(on_s0))
    held.append(6 * np.flatnonzero(z0) + 1)
    K2 = _two_by_two(K, np.concatenate(held), 6 * np.flatnonzero(on_sw), 6 * np.flatnonzero(zl) + 1)
    return CellResponse(K2, w, l, t, dofs=int(6 * N))
