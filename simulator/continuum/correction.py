"""A declared correction of the reduced model's beams: rigid joint offsets.

The reduced model's struts are Euler-Bernoulli beams between node points. A real joint
is a block of the cells' material about b wide where the struts meet, far stiffer than a
strut: it shortens each strut's flexible length. The classical honeycomb correction
(Masters and Evans, Compos. Struct. 35, 1996) makes an end region of length a rigid:

    flexible length L' = L - a1 - a2,  axial and torsion stiffness x L / L',
    bending stiffness x (L / L')^3     (exact for the clamped-guided "S" mode that a
                                        lattice strut deforms in; the beam element's
                                        other bending mode is then too stiff by L'^2/L^2)

with a = joint_mm / 2 at every end that is a joint (where struts meet at an angle; a
straight run through a node, e.g. the bar through a bar end or a wall split at a seam,
has none). joint_mm defaults to the strut width b (the joint discs of the continuum's
geometry, simulator.continuum.mesh). L' is kept at least L / 4 (a choice: the shortest
struts, the PPR walls of length g, would otherwise become rigid with a wide joint).

This is an OPTION, applied to a built geometry.Model (EA, GJ, EIy, EIz per element); it
does not change the reduced model's default. It keeps the model's speed (same elements).
"""

from __future__ import annotations

import numpy as np

from simulator.geometry import Model

MIN_FLEXIBLE_FRACTION = 0.25


def joint_nodes(X: np.ndarray, beams: np.ndarray, period: float | None = None) -> np.ndarray:
    """(N,) bool: the node is a joint (its struts are not all along one line)."""
    N = len(X)
    d = X[beams[:, 1]] - X[beams[:, 0]]
    d /= np.linalg.norm(d, axis=1)[:, None]
    first = -np.ones(N, np.int64)
    joint = np.zeros(N, bool)
    for e, (a, b) in enumerate(beams):
        for node in (a, b):
            if first[node] < 0:
                first[node] = e
            elif abs(abs(float(d[first[node]] @ d[e])) - 1.0) > 1e-6:
                joint[node] = True
    return joint


def rigid_joint_offsets(model: Model, joint_mm: float | None = None, nsub: int = 1) -> Model:
    """Scale the beams of a built model for rigid joints (in place; returns the model).

    joint_mm: the joint's size (None: each element's own width b); nsub: the elements
    per strut the model was built with (the strut length is nsub x the element length;
    only the end elements of a strut touch a joint, but the factors are the strut's, so
    every element of a strut gets them: uniform scaling keeps the strut's S-mode exact)."""
    beams = model.beams
    X = model.X
    ends = beams if nsub == 1 else _strut_ends(model, nsub)
    joint = joint_nodes(X, ends)
    b = model.beam_b if joint_mm is None else np.full(len(beams), float(joint_mm))
    strut = np.repeat(np.arange(len(ends)), nsub) if nsub > 1 else np.arange(len(beams))
    L = np.linalg.norm(X[ends[:, 1]] - X[ends[:, 0]], axis=1)[strut]
    a = 0.5 * b * (joint[ends[strut, 0]].astype(float) + joint[ends[strut, 1]])
    Lf = np.maximum(L - a, MIN_FLEXIBLE_FRACTION * L)
    r = L / Lf
    model.EA *= r
    model.GJ *= r
    model.EIy *= r**3
    model.EIz *= r**3
    model.info["correction"] = {
        "name": "rigid_joint_offsets",
        "joint_mm": joint_mm,
        "flexible_fraction_min": float(np.min(1 / r)),
    }
    return model


def _strut_ends(model: Model, nsub: int) -> np.ndarray:
    """End nodes of each strut of a model built with nsub elements per strut."""
    e = model.beams.reshape(-1, nsub, 2)
    return np.column_stack([e[:, 0, 0], e[:, -1, 1]])


def effective_widths(model: Model, E: float, nu: float, t: float, b_by_kind: dict) -> Model:
    """Give each cell type its own effective in-surface width (in place; returns the model).

    b_by_kind: {"N": b_N, "P": b_P} in mm, e.g. from the cell reference (the width whose
    beam cell has the continuum cell's axial stiffness, study.effective_width). The
    sections follow geometry.beam_section, as the reduced model's own."""
    from simulator.geometry import beam_section

    for kind, b in b_by_kind.items():
        sel = model.beam_kind == kind
        EA, GJ, EIy, EIz = beam_section(E, nu, float(b), t)
        ratio = model.EA[sel] / (E * model.beam_b[sel] * t)  # keeps any per-beam share
        model.EA[sel] = EA * ratio
        model.GJ[sel] = GJ * ratio
        model.EIy[sel] = EIy * ratio
        model.EIz[sel] = EIz * ratio
        model.beam_b[sel] = float(b)
    model.info["correction"] = {"name": "effective_widths", "b_by_kind_mm": dict(b_by_kind)}
    return model
