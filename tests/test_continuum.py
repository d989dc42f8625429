"""simulator.continuum: the 3-D cell reference and the reduced beams on the same cell.

Each check has an independent reference: the material's own constants (a full box),
Gibson-Ashby's closed form (slender struts), hand-computed correction factors. The study
itself (`python -m simulator.continuum`) is not run here; a slow test runs its pipeline
on the coarsest mesh."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from simulator.design import Design
from simulator.verify import gibson_ashby_poisson

pytest.importorskip("skfem")
pytest.importorskip("gmsh")

from simulator.continuum.cell import beam_cell, continuum_cell, solid_response  # noqa: E402
from simulator.continuum.correction import joint_nodes, rigid_joint_offsets  # noqa: E402
from simulator.continuum.mesh import box_mesh  # noqa: E402
from simulator.verify import flat_patch_model  # noqa: E402

D = Design()
GEO = dict(w=D.w_mm, l=D.l_mm, g=D.g_mm, b=D.b_mm, t=D.t_mm, E=D.E_MPa, nu=D.nu)


def test_a_full_box_has_the_materials_own_constants():
    """Uniaxial stress in a solid block: E and nu exactly (P2 holds linear fields exactly),
    in both directions: checks the symmetry-plane conditions, the condensation and the
    formulas of nu and E (nominal over w t and l t)."""
    w, l, t = GEO["w"], GEO["l"], GEO["t"]
    p, c = box_mesh(w, l, t, h=2.5)
    r = solid_response(p, c, w, l, t, E=7.02, nu=0.33)
    assert r.E_z_MPa == pytest.approx(7.02, rel=1e-8)
    assert r.E_s_MPa == pytest.approx(7.02, rel=1e-8)
    assert r.nu_zs == pytest.approx(0.33, rel=1e-8)
    assert r.nu_sz == pytest.approx(0.33, rel=1e-8)


@pytest.mark.parametrize("kind", ["N", "P"])
def test_slender_beam_cell_tends_to_gibson_ashby(kind):
    """b -> 0: bending-dominated, nu_sz -> +-w^2 / (l (l - 2g)) (the closed form neglects
    the struts' stretching, of relative size (b / L)^2: 1e-3 at b = 0.1 mm)."""
    r = beam_cell(kind, **{**GEO, "b": 0.1})
    ga = gibson_ashby_poisson(kind, GEO["w"], GEO["l"], GEO["g"])
    assert r.nu_sz == pytest.approx(ga, rel=3e-3)  # measured 1.1e-3 (both types)


def test_beam_cell_agrees_with_the_reduced_models_flat_patch():
    """Symmetry planes on one cell against verify.effective_poisson (an 8 x 8 open patch,
    the centre cells' bar ends): the same beams, another set of boundary conditions."""
    from simulator.verify import effective_poisson

    b = 0.4
    one = beam_cell("P", **{**GEO, "b": b}).nu_sz
    patch = effective_poisson("P", GEO["w"], GEO["l"], GEO["g"], 8, 8, b=b, t=GEO["t"])
    assert one == pytest.approx(patch, rel=0.03)  # measured 1.4 %


def test_rigid_joint_offsets_by_hand():
    """A cell's struts: joint nodes are where struts meet at an angle; a strut of length L
    between two joints gets EI x (L / (L - b))^3 and EA x L / (L - b)."""
    m = flat_patch_model("N", GEO["w"], GEO["l"], GEO["g"], 1, 1, E=7.02, b=1.57, t=2.0)
    joint = joint_nodes(m.X, m.beams)
    sz = {tuple(np.round(x[:2], 6)): j for x, j in zip(m.X, joint)}
    w, l, g = GEO["w"], GEO["l"], GEO["g"]
    assert sz[(0.0, round(g / 2, 6))]  # c1: wall and strut
    assert sz[(round(w / 2, 6), round(l / 2 - g / 2, 6))]  # a1: two struts and the bar
    assert not sz[(round(w / 2, 6), 0.0)]  # b1: the bar runs straight on
    EIz0, EA0 = m.EIz.copy(), m.EA.copy()
    rigid_joint_offsets(m)
    c1a1 = 0  # CELL_BEAMS[0] = (c1, a1)
    L = math.hypot(w / 2, l / 2 - g)
    r = L / (L - 1.57)
    assert m.EIz[c1a1] == pytest.approx(EIz0[c1a1] * r**3, rel=1e-12)
    assert m.EA[c1a1] == pytest.approx(EA0[c1a1] * r, rel=1e-12)
    bar = 4  # CELL_BEAMS[4] = (b1, a1): one joint end only
    Lb = l / 2 - g / 2
    assert m.EIz[bar] == pytest.approx(EIz0[bar] * (Lb / (Lb - 0.785)) ** 3, rel=1e-12)


def test_cli_bad_out_folder_is_a_one_line_error(capsys, tmp_path):
    """Exit 2 with one line on stderr, nothing on stdout, nothing solved or written."""
    from simulator.continuum.__main__ import main

    assert main(["--quick", "--out", "/no/such/dir/x.json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1
    assert main(["--only-ring", "--out", str(tmp_path / "none.json")]) == 2
    assert not (tmp_path / "none.json").exists()


def test_recorded_study_has_the_issues_fields():
    """simulator/reproduction/continuum.json (python -m simulator.continuum): the schema of
    issue 24 and at least three meshes per case, refined."""
    from simulator.continuum.__main__ import RESULTS

    doc = json.loads(RESULTS.read_text())
    assert doc["cases"]
    for c in doc["cases"]:
        assert {"name", "quantity", "reduced", "continuum", "error_pct", "meshes"} <= set(c)
        hs = [m["h_mm"] for m in c["meshes"]]
        assert len(hs) >= 3 and hs == sorted(hs, reverse=True)
        assert c["continuum"] == c["meshes"][-1]["value"]
        assert c["error_pct"] == pytest.approx(
            100 * (c["reduced"] - c["continuum"]) / abs(c["continuum"])
        )


@pytest.mark.slow
def test_pipeline_on_a_coarse_mesh():
    """The continuum cell end to end on a coarse mesh: the signs of the two Poisson
    effects (NPR negative, PPR positive, both ways), and a stiffer cell than the beams'
    (the joints: the reduced model's point joints leave the struts their full length)."""
    for kind, sign in (("N", -1.0), ("P", 1.0)):
        r = continuum_cell(kind, **GEO, h=2.0)
        beams = beam_cell(kind, **GEO)
        assert sign * r.nu_zs > 0 and sign * r.nu_sz > 0
        assert r.E_z_MPa > beams.E_z_MPa and r.E_s_MPa > beams.E_s_MPa
        assert r.dofs > 1000


def test_ring_machinery_on_the_bare_tube_is_the_thick_walled_cylinder():
    """The ring's conditions (pressure on the inner face, the cap's load on the plane
    section, mirror planes) on the bare tube: closed-end thick cylinder (Lame),
    eps_z = P r_i^2 / (r_o^2 - r_i^2) (1 - 2 nu) / E, no curvature. nu = 0.3 here (at the
    rubber's 0.49 the axial strain nearly vanishes and would check little)."""
    from simulator.continuum.ring import continuum_ring

    d = Design()
    r = continuum_ring(d, 2.0, rubber_nu=0.3, lattice=False)
    ri, ro, E = d.R_mm - d.T_mm, d.R_mm, 2 * d.mu_MPa * 1.3
    eps_z = 1e-3 * ri**2 / (ro**2 - ri**2) * (1 - 0.6) / E
    assert r.eps0_per_kPa == pytest.approx(eps_z, rel=0.02)  # measured 0.72 % (facets)
    assert abs(r.kappa_per_kPa * d.R_mm) < 1e-4 * eps_z
