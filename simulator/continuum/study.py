"""The model-form study: the cells in 3-D against the reduced beams, and what follows.

run_study() returns the JSON document of `python -m simulator.continuum`: `cases`, one per
(cell type, quantity), each with the reduced model's value, the continuum's on its finest
mesh, error_pct = 100 (reduced - continuum) / |continuum| and the mesh-convergence rows;
`corrections`: the declared beam corrections against the same continuum values, and the
whole actuator's angle with and without them (the reduced model's own solver).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from simulator.continuum.cell import beam_cell, continuum_cell
from simulator.continuum.correction import effective_widths, rigid_joint_offsets
from simulator.design import Design

FULL_MESHES_MM = (1.0, 0.6, 0.4, 0.3)
QUICK_MESHES_MM = FULL_MESHES_MM[:2]
QUANTITIES = {
    "nu_zs": "Poisson's ratio, stretched along the tube (z): -eps_s / eps_z",
    "E_z_MPa": "effective modulus along z, MPa (force over the cell's gross section w t)",
    "nu_sz": "Poisson's ratio, stretched around the tube (s): -eps_z / eps_s",
    "E_s_MPa": "effective modulus around s, MPa (force over the cell's gross section l t)",
}
KIND_NAMES = {"N": "NPR", "P": "PPR"}
ACTUATOR_PRESSURES_KPA = (5.0, 15.0, 25.0)


def _say(progress, text: str) -> None:
    if progress is not None:
        progress(text)


def cell_geometry(design: Design) -> dict:
    d = design
    return {
        "w": d.w_mm,
        "l": d.l_mm,
        "g": d.g_mm,
        "b": d.b_mm,
        "t": d.t_mm,
        "E": d.E_MPa,
        "nu": d.nu,
    }


def pct(a: float, ref: float) -> float:
    return 100.0 * (a - ref) / abs(ref)


def cell_cases(design: Design, meshes_mm=FULL_MESHES_MM, progress=None) -> tuple[list, dict]:
    """The 8 cell cases (2 types x 4 quantities) and the raw continuum rows per type."""
    geo = cell_geometry(design)
    cases, raw = [], {}
    for kind in ("N", "P"):
        red = beam_cell(kind, **geo)
        rows = []
        for h in meshes_mm:
            r = continuum_cell(kind, **geo, h=h)
            rows.append(r)
            q = r.quantities()
            _say(
                progress,
                f"cell {KIND_NAMES[kind]} h = {h:g} mm: {r.dofs} dofs, {r.wall_s:.1f} s, "
                + ", ".join(f"{k} {v:.4g}" for k, v in q.items()),
            )
        raw[kind] = {"reduced": red, "continuum": rows}
        for qname, desc in QUANTITIES.items():
            vals = [r.quantities()[qname] for r in rows]
            fine = vals[-1]
            change = pct(vals[-1], vals[-2]) if len(vals) > 1 else None
            cases.append(
                {
                    "name": f"cell {KIND_NAMES[kind]}",
                    "quantity": qname,
                    "description": desc,
                    "reduced": red.quantities()[qname],
                    "reduced_dofs": red.dofs,
                    "continuum": fine,
                    "error_pct": pct(red.quantities()[qname], fine),
                    "mesh_change_pct": change,  # finest vs the one before it
                    "meshes": [
                        {"h_mm": r.h_mm, "dofs": int(r.dofs), "value": v, "wall_s": r.wall_s}
                        for r, v in zip(rows, vals)
                    ],
                }
            )
    return cases, raw


def effective_width(kind: str, geo: dict, target_E_z: float) -> float:
    """The in-surface width whose beam cell has the continuum's axial modulus E_z."""
    from scipy.optimize import brentq

    def f(b):
        return beam_cell(kind, **{**geo, "b": b}).E_z_MPa - target_E_z

    return float(brentq(f, 0.5 * geo["b"], 3.0 * geo["b"], xtol=1e-5))


def actuator_angles(design: Design, correct=None, pressures=ACTUATOR_PRESSURES_KPA) -> list:
    """The reduced model's tip angle (deg) through the pressures, its beams corrected by
    correct(model) (None: the reduced model as is; then this equals path.solve_path)."""
    from simulator.geometry import build_model
    from simulator.path import DEFAULT_NSUB, DEFAULT_TUBE_NODES
    from simulator.solver import Problem, continuation

    model = build_model(design, nsub=DEFAULT_NSUB, tube_nodes=DEFAULT_TUBE_NODES)
    if correct is not None:
        correct(model)
    problem = Problem(model)
    run = continuation(problem, list(pressures), dp0=5.0, unit=" kPa")
    c = model.master
    out = []
    for p, s in run.states:
        out.append((p, math.degrees(math.acos(float(np.clip(s.R[c][2, 2], -1.0, 1.0))))))
    return out


def extrapolate(meshes: list) -> dict | None:
    """Richardson's estimate from the last three meshes: f(h) = f0 + C h^p solved for
    f0, C, p (None when the values do not change monotonically or p leaves [0.3, 6]).
    An estimate of where the reference converges, not a measurement: with p from three
    meshes it is uncertain by about its distance from the finest value."""
    from scipy.optimize import brentq

    if len(meshes) < 3:
        return None
    (h1, f1), (h2, f2), (h3, f3) = [(m["h_mm"], m["value"]) for m in meshes[-3:]]
    if (f2 - f1) * (f3 - f2) <= 0:
        return None
    ratio = (f2 - f1) / (f3 - f2)

    def g(q):
        return (h1**q - h2**q) / (h2**q - h3**q) - ratio

    try:
        q = brentq(g, 0.3, 6.0)
    except ValueError:
        return None
    c = (f2 - f3) / (h2**q - h3**q)
    f0 = f3 - c * h3**q
    return {"value": float(f0), "order": float(q), "finest_off_pct": pct(f3, f0)}


def derive(doc: dict) -> dict:
    """Add to each case what its recorded meshes say: the extrapolated value and the
    reduced model's error against it (error_extrapolated_pct)."""
    for c in doc.get("cases", []):
        ex = extrapolate(c["meshes"])
        c["extrapolated"] = ex
        c["error_extrapolated_pct"] = None if ex is None else pct(c["reduced"], ex["value"])
    return doc


def fine_values(cases: list) -> dict:
    """{kind: {quantity: the continuum's finest value}} of the cell cases."""
    out: dict = {}
    for c in cases:
        for k, name in KIND_NAMES.items():
            if c["name"] == f"cell {name}":
                out.setdefault(k, {})[c["quantity"]] = c["continuum"]
    return out


def corrections(design: Design, fine: dict, progress=None, actuator: bool = True) -> dict:
    """Both declared corrections against the continuum's finest values fine_values()."""
    geo = cell_geometry(design)
    out = {}
    rj = {k: beam_cell(k, **geo, section=rigid_joint_offsets).quantities() for k in fine}
    b_eff = {k: effective_width(k, geo, fine[k]["E_z_MPa"]) for k in fine}

    def eff_section(kind):
        def apply(model):
            effective_widths(model, geo["E"], geo["nu"], geo["t"], {kind: b_eff[kind]})

        return apply

    ew = {k: beam_cell(k, **geo, section=eff_section(k)).quantities() for k in fine}
    for name, vals, doc in (
        (
            "rigid_joint_offsets",
            rj,
            "rigid end zones b/2 at every joint: EA, GJ x L/L', EI x (L/L')^3 (Masters-Evans)",
        ),
        (
            "effective_widths",
            ew,
            "per cell type the width b whose beam cell has the continuum's E_z (fitted on E_z "
            "only; nu_zs, nu_sz, E_s are then checks)",
        ),
    ):
        out[name] = {
            "doc": doc,
            "cells": {
                KIND_NAMES[k]: {
                    q: {"corrected": v, "error_pct": pct(v, fine[k][q])} for q, v in vals[k].items()
                }
                for k in vals
            },
        }
    out["effective_widths"]["b_mm"] = {KIND_NAMES[k]: v for k, v in b_eff.items()}
    if actuator:
        t0 = time.perf_counter()
        before = actuator_angles(design)
        _say(progress, f"actuator, reduced model: {before} ({time.perf_counter() - t0:.1f} s)")
        out["actuator_before"] = [{"pressure_kPa": p, "angle_deg": a} for p, a in before]
        for name, fn in (
            ("rigid_joint_offsets", rigid_joint_offsets),
            (
                "effective_widths",
                lambda m: effective_widths(m, geo["E"], geo["nu"], geo["t"], b_eff),
            ),
        ):
            t0 = time.perf_counter()
            after = actuator_angles(design, fn)
            _say(progress, f"actuator, {name}: {after} ({time.perf_counter() - t0:.1f} s)")
            out[name]["actuator"] = [{"pressure_kPa": p, "angle_deg": a} for p, a in after]
    return out


def slender_check(design: Design, b: float, meshes_mm, progress=None) -> dict:
    """The same cell comparison with slender struts: the gap must shrink (beam theory's
    limit), which tells a model-form gap from an error of either code."""
    geo = {**cell_geometry(design), "b": b}
    out = {"b_mm": b, "cells": {}}
    for kind in ("N", "P"):
        red = beam_cell(kind, **geo).quantities()
        rows = []
        for h in meshes_mm:
            r = continuum_cell(kind, **geo, h=h)
            rows.append({"h_mm": h, "dofs": int(r.dofs), **r.quantities()})
            _say(progress, f"slender b = {b:g} {KIND_NAMES[kind]} h = {h:g}: {rows[-1]}")
        out["cells"][KIND_NAMES[kind]] = {
            "reduced": red,
            "meshes": rows,
            "error_pct": {q: pct(red[q], rows[-1][q]) for q in red},
        }
    return out


RING_MESHES_MM = (2.0, 1.4, 1.0)
RING_QUANTITIES = {
    "eps_axial_NPR_per_kPa": "axial strain of the NPR half at radius R, per kPa (linear)",
    "eps_axial_PPR_per_kPa": "axial strain of the PPR half at radius R, per kPa (linear)",
    "curvature_per_m_per_kPa": "curvature of the axis, 1/m per kPa (bending angle per length)",
}


def ring_cases(design: Design, meshes_mm=RING_MESHES_MM, progress=None) -> list:
    """The ring of cells on its tube segment (simulator.continuum.ring), 3 quantities."""
    from simulator.continuum.ring import continuum_ring, reduced_ring

    red = reduced_ring(design)
    _say(progress, f"ring, reduced model: {red.quantities()}")
    rows = []
    for h in meshes_mm:
        r = continuum_ring(design, h)
        rows.append(r)
        _say(progress, f"ring h = {h:g} mm: {r.dofs} dofs, {r.wall_s:.1f} s, {r.quantities()}")
    cases = []
    for qname, desc in RING_QUANTITIES.items():
        vals = [float(r.quantities()[qname]) for r in rows]
        rv = float(red.quantities()[qname])
        cases.append(
            {
                "name": "ring",
                "quantity": qname,
                "description": desc,
                "reduced": rv,
                "reduced_dofs": red.dofs,
                "continuum": vals[-1],
                "error_pct": pct(rv, vals[-1]),
                "mesh_change_pct": pct(vals[-1], vals[-2]) if len(vals) > 1 else None,
                "meshes": [
                    {"h_mm": r.h_mm, "dofs": int(r.dofs), "value": v, "wall_s": r.wall_s}
                    for r, v in zip(rows, vals)
                ],
            }
        )
    return cases


ACTUATOR_MESHES_MM = (5.0, 4.0, 3.0)


def actuator_case_of(reduced: float, reduced_dofs: int, rows: list) -> dict:
    """The whole actuator's case from the reduced value and the continuum's mesh rows."""
    vals = [m["value"] for m in rows]
    return {
        "name": "actuator",
        "quantity": "angle_deg_per_kPa",
        "description": "tip angle per kPa at small pressure (linear), whole actuator",
        "reduced": reduced,
        "reduced_dofs": reduced_dofs,
        "continuum": vals[-1],
        "error_pct": pct(reduced, vals[-1]),
        "mesh_change_pct": pct(vals[-1], vals[-2]) if len(vals) > 1 else None,
        "meshes": rows,
    }


def actuator_case(design: Design, meshes_mm=ACTUATOR_MESHES_MM, progress=None) -> dict:
    """The whole actuator in 3-D (simulator.continuum.actuator), coarse meshes."""
    from simulator.continuum.actuator import continuum_actuator, reduced_actuator

    red = reduced_actuator(design)
    rows = []
    for h in meshes_mm:
        r = continuum_actuator(design, h, progress=progress)
        rows.append(
            {"h_mm": h, "dofs": int(r.dofs), "value": r.angle_deg_per_kPa, "wall_s": r.wall_s}
        )
        _say(progress, f"actuator h = {h:g} mm: {rows[-1]}")
    return actuator_case_of(red, 0, rows)


def update_actuator(doc: dict, design: Design | None = None, progress=None) -> dict:
    design = Design() if design is None else design
    doc["cases"] = [c for c in doc["cases"] if c["name"] != "actuator"]
    doc["cases"].append(actuator_case(design, progress=progress))
    return derive(doc)


TREND_NS = (6, 10)
TREND_MESHES_MM = (2.0, 1.4)


def ring_trend(design: Design, ns=TREND_NS, meshes_mm=TREND_MESHES_MM, progress=None) -> dict:
    """The ring's curvature at other n on two coarse meshes: whether the reduced model's
    excess grows with the cells' stubbiness (larger n). Read at the same mesh size as the
    n = 8 ring's rows, so the reference's mesh error largely cancels in the comparison."""
    from simulator.continuum.ring import continuum_ring, reduced_ring

    q = "curvature_per_m_per_kPa"
    out = {"quantity": q, "meshes_mm": list(meshes_mm), "by_n": {}}
    for n in ns:
        d = design.replace(n=n)
        red = float(reduced_ring(d).quantities()[q])
        rows = []
        for h in meshes_mm:
            r = continuum_ring(d, h)
            rows.append({"h_mm": h, "dofs": int(r.dofs), "value": float(r.quantities()[q])})
            _say(
                progress, f"ring n = {n} h = {h:g} mm: {r.dofs} dofs, {r.wall_s:.1f} s, {rows[-1]}"
            )
        out["by_n"][str(n)] = {
            "reduced": red,
            "meshes": rows,
            "error_pct": [pct(red, m["value"]) for m in rows],
        }
    return out


def ring_interface_check(design: Design, meshes_mm=TREND_MESHES_MM, progress=None) -> dict:
    """The one-surface question: the ring with the tube's mid-surface at R (lattice outside
    it) instead of the interface at R, at the same meshes: how much the reduced model's
    single surface leaves open."""
    from simulator.continuum.ring import continuum_ring

    rows = []
    for h in meshes_mm:
        r = continuum_ring(design, h, interface_offset_mm=design.T_mm / 2)
        rows.append(
            {"h_mm": h, "dofs": int(r.dofs), **{k: float(v) for k, v in r.quantities().items()}}
        )
        _say(progress, f"ring, tube mid-surface at R, h = {h:g} mm: {r.wall_s:.1f} s, {rows[-1]}")
    return {"interface_offset_mm": design.T_mm / 2, "meshes": rows}


def update_ring_interface(doc: dict, design: Design | None = None, progress=None) -> dict:
    design = Design() if design is None else design
    doc["ring_interface"] = ring_interface_check(design, progress=progress)
    return derive(doc)


def update_ring_trend(doc: dict, design: Design | None = None, progress=None) -> dict:
    design = Design() if design is None else design
    doc["ring_trend"] = ring_trend(design, progress=progress)
    return derive(doc)


def update_corrections(doc: dict, design: Design | None = None, progress=None) -> dict:
    """Recompute the corrections of a recorded study from its recorded continuum values."""
    design = Design() if design is None else design
    doc["corrections"] = corrections(design, fine_values(doc["cases"]), progress)
    return derive(doc)


def update_ring(doc: dict, design: Design | None = None, progress=None) -> dict:
    """Replace the ring cases of a recorded study (the cells' part is kept as it is)."""
    design = Design() if design is None else design
    t0 = time.perf_counter()
    cases = [c for c in doc.get("cases", []) if c["name"] != "ring"]
    doc["cases"] = cases + ring_cases(design, RING_MESHES_MM, progress)
    doc["ring_wall_s"] = time.perf_counter() - t0
    return derive(doc)


def run_study(
    design: Design | None = None, quick: bool = False, progress=None, ring: bool = True
) -> dict:
    """The whole study (quick: the coarsest two meshes of the cell cases, nothing else)."""
    from simulator.provenance import core_fingerprint

    design = Design() if design is None else design
    t0 = time.perf_counter()
    meshes = QUICK_MESHES_MM if quick else FULL_MESHES_MM
    cases, raw = cell_cases(design, meshes, progress)
    if ring and not quick:
        cases += ring_cases(design, RING_MESHES_MM, progress)
    doc = {
        "schema": "softbend.continuum/1",
        "quick": quick,
        "design": design.to_dict(),
        "method": {
            "continuum": "scikit-fem, linear elasticity, quadratic (P2) tetrahedra of a gmsh "
            "mesh of the cell solid (struts b wide, disc joints of diameter b, extruded t)",
            "reduced": "simulator.mechanics.beam_hessian (the reduced model's beam) at the "
            "reference state, one element per strut",
            "boundary_conditions": "periodic lattice of one cell type as symmetry planes",
        },
        "cases": cases,
    }
    doc["corrections"] = corrections(design, fine_values(cases), progress, actuator=not quick)
    if not quick:
        doc["slender_check"] = slender_check(design, 0.8, (0.5, 0.35), progress)
        if ring:
            doc["ring_trend"] = ring_trend(design, progress=progress)
            doc["ring_interface"] = ring_interface_check(design, progress=progress)
            doc["cases"].append(actuator_case(design, progress=progress))
    doc["wall_s"] = time.perf_counter() - t0
    doc["core_fingerprint"] = core_fingerprint()
    doc["machine"] = _machine()
    return derive(doc)


def _machine() -> dict:
    import os
    import platform

    try:
        load = os.getloadavg()[0]
    except OSError:
        load = None
    return {"cpus": os.cpu_count(), "python": platform.python_version(), "load_1min": load}


def stderr_progress(text: str) -> None:
    print(text, file=sys.stderr, flush=True)
