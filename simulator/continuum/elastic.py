"""The continuum's one material law: isotropic linear elasticity as a scikit-fem form."""

from __future__ import annotations


def elasticity_form(E: float, nu: float):
    """The bilinear form of isotropic linear elasticity (E in MPa), written out: 3x faster
    than skfem.models.elasticity's C(eps), which builds identity tensors per basis pair."""
    from skfem import BilinearForm
    from skfem.helpers import ddot, div, sym_grad

    lam, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))

    @BilinearForm
    def elasticity(u, v, _):
        return 2 * mu * ddot(sym_grad(u), sym_grad(v)) + lam * div(u) * div(v)

    return elasticity


def bonded_stiffness(mesh, element, is_lattice, design, rubber_nu: float):
    """The stiffness of the bonded solid: the tube's rubber (E = 2 mu (1 + nu), nearly
    incompressible) on the tetrahedra that are not lattice, the cells' (E, nu) on those that
    are (none: rubber only)."""
    import numpy as np
    from skfem import Basis, asm

    E_r = 2 * design.mu_MPa * (1 + rubber_nu)
    rubber = Basis(mesh, element, elements=np.flatnonzero(~is_lattice))
    K = asm(elasticity_form(E_r, rubber_nu), rubber)
    if is_lattice.any():
        cells = Basis(mesh, element, elements=np.flatnonzero(is_lattice))
        K = K + asm(elasticity_form(design.E_MPa, design.nu), cells)
    return K
