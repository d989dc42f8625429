"""The 3-D continuum reference of the reduced model (issue 24): how far its form is off.

    from simulator.continuum import run_study, continuum_cell, beam_cell, CellResponse
    from simulator.continuum import rigid_joint_offsets, effective_widths   # corrections
    doc = run_study(quick=True, progress=print)      # the JSON of python -m simulator.continuum
    r = continuum_cell("N", w, l, g, b, t, E, nu, h=0.4)   # one cell in 3-D (P2 tets)
    r.nu_zs, r.E_z_MPa, r.nu_sz, r.E_s_MPa, r.dofs, r.wall_s
    beam_cell("N", w, l, g, b, t, E, nu)             # the reduced model's beams, same cell

Needs scikit-fem and gmsh (pyproject.toml); the reduced model does not.
"""

from simulator.continuum.cell import CellResponse, beam_cell, continuum_cell
from simulator.continuum.correction import effective_widths, rigid_joint_offsets
from simulator.continuum.study import run_study

__all__ = [
    "CellResponse",
    "beam_cell",
    "continuum_cell",
    "effective_widths",
    "rigid_joint_offsets",
    "run_study",
]
