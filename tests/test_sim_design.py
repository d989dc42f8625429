"""Design: defaults, constructors, TOML, validation with one-line reasons; geometry counts."""

import math

import numpy as np
import pytest

from simulator import Design, DesignError
from simulator.design import read_layout_file
from simulator.geometry import build_lattice, build_model


def test_default_is_the_papers_prototype():
    d = Design()
    assert (d.L_mm, d.R_mm, d.m, d.n, d.layout) == (80.0, 15.0, 16, 8, "half")
    assert d.E_MPa == pytest.approx(7.02)
    assert d.l_over_w == pytest.approx(1.70, abs=0.005)  # the paper's l/w at n = 8
    assert Design(n=7).l_over_w == pytest.approx(1.94, abs=0.005)


def test_from_hardness_uses_table_1():
    assert Design.from_hardness("70A", n=8).E_MPa == pytest.approx(7.02)
    assert Design.from_hardness("90A").E_MPa == pytest.approx(19.46)
    with pytest.raises(DesignError):
        Design.from_hardness("20A")


def test_to_dict_has_every_parameter_with_units(tmp_path):
    d = Design(n=7, E_MPa=10.0)
    data = d.to_dict()
    for key in (
        "L_mm",
        "R_mm",
        "m",
        "n",
        "T_mm",
        "b_mm",
        "t_mm",
        "g_mm",
        "mu_MPa",
        "E_MPa",
        "nu",
        "layout",
    ):
        assert key in data
    assert Design.from_dict(data) == d


def test_toml_round_trip_and_hardness_key(tmp_path):
    p = tmp_path / "d.toml"
    p.write_text('n = 9\nhardness = "80A"\nlayout = "ppr"\n')
    d = Design.from_toml(p)
    assert (d.n, d.layout) == (9, "ppr")
    assert d.E_MPa == pytest.approx(11.76)
    p.write_text("[design]\nn = 6\nE_MPa = 5.0\n")
    assert Design.from_toml(p).n == 6


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"g_mm": 5.0}, "l/2"),
        ({"b_mm": 2.5}, "less than g"),
        ({"n": 0}, "at least 1"),
        ({"T_mm": -1.0}, "positive"),
        ({"E_MPa": 0.0}, "positive"),
        ({"layout": "zigzag"}, "unknown layout"),
        ({"m": 15}, "even"),
        ({"nu": 0.6}, "nu"),
        ({"n": 2.5}, "whole number"),
        ({"layout": ("NP" * 8,) * 7}, "rows"),
        ({"layout": ("NX" * 8,) * 8}, "N or P"),
    ],
)
def test_invalid_designs_fail_before_meshing_with_one_line(kwargs, words):
    with pytest.raises(DesignError) as exc:
        Design(**kwargs)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg


def test_bad_toml_reports_one_line(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("n = = 3")
    with pytest.raises(DesignError, match="not valid TOML"):
        Design.from_toml(p)
    p.write_text("spam = 3")
    with pytest.raises(DesignError, match="unknown design key"):
        Design.from_toml(p)


def test_layout_map_and_file(tmp_path):
    rows = ["N" * 8 + "P" * 8] * 8
    d = Design(layout=rows)
    assert d.cell_types() == Design().cell_types()
    f = tmp_path / "layout.txt"
    f.write_text("# graded\n" + "\n".join(["P" * 16] * 4 + ["N" * 16] * 4) + "\n")
    d = Design(layout=read_layout_file(f))
    types = d.cell_types()
    assert types[0] == ["N"] * 16 and types[-1] == ["P"] * 16  # top row first in the file


def test_lattice_counts_match_the_notes():
    d = Design()
    lat = build_lattice(d.cell_types(), d.w_mm, d.l_mm, d.g_mm, periodic=True)
    assert (len(lat.sz), len(lat.beams)) == (688, 928)
    # seam walls are split: every wall beam lies on a line s = k w, no overlaps
    b = lat.beams
    assert len({tuple(sorted(e)) for e in b.tolist()}) == len(b)


def test_tube_mesh_is_closed_periodic_and_uses_junction_nodes():
    d = Design()
    m = build_model(d, nsub=2, tube_nodes="junctions")
    nj = m.info["n_junction_nodes"]
    used = np.unique(m.tris)
    # the stated choice: triangles use junction nodes (and end-ring nodes) only
    assert np.all((used < nj) | (used >= m.info["n_beam_nodes"]))
    # every triangle is outward, the mesh covers the whole unrolled surface once
    X = m.X
    t = m.tris
    nrm = np.cross(X[t[:, 1]] - X[t[:, 0]], X[t[:, 2]] - X[t[:, 0]])
    cen = X[t].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", nrm[:, :2], cen[:, :2]) > 0)
    assert m.info["n_boundary_edges"] == 2 * (2 * d.m)  # only the two end rings are open
    V = (
        np.einsum(
            "ij,ij->i", X[m.vol_tris[:, 0]], np.cross(X[m.vol_tris[:, 1]], X[m.vol_tris[:, 2]])
        ).sum()
        / 6
    )
    assert V == pytest.approx(math.pi * d.R_mm**2 * d.L_mm, rel=0.03)
    m2 = build_model(d, nsub=2, tube_nodes="all")
    assert len(m2.tris) > len(m.tris)
    assert np.any((np.unique(m2.tris) >= nj) & (np.unique(m2.tris) < m2.info["n_beam_nodes"]))
