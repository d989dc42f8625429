"""`softbend design`: the target file, station angles, trust ranges, layouts, the search.

References are independent of the search: a target made from a known design (the truth
is the design's own b), the mirror symmetry of a uniform actuator (its middle ring turns
by half the tip angle), a bend confined to the lower half (the upper half stays straight),
the rotation of a map (the bend direction turns by 360/m per cell).
"""

from __future__ import annotations

import json

import pytest

from rig import cli
from simulator import Design, solve_path
from simulator.inverse import evaluate, meets_all, rank_key, residuals, trust_excess
from simulator.layouts import layout_family, rotated
from simulator.targets import (
    TargetError,
    angle_at_station,
    direction_deg,
    parse_targets,
    station_angles,
    trust_report,
)

DERIVED = ("l_mm", "w_mm", "l_over_w", "E_over_mu")
ANGLE = {"quantity": "angle_deg", "at_kPa": 10, "value": 10.0, "tolerance": 0.5}


def write(path, text):
    path.write_text(text)
    return path


# --------------------------------------------------------------------------- the target file


@pytest.mark.parametrize(
    "data, says",
    [
        ({}, "no [[target]]"),
        ({"target": [{**ANGLE, "quantity": "twist"}]}, "quantity must be one of"),
        ({"target": [{**ANGLE, "at_kPa": 45}]}, "above the 30 kPa limit"),
        ({"target": [{**ANGLE, "tolerance": 0}]}, "positive tolerance"),
        ({"target": [{"quantity": "angle_deg", "at_kPa": 10}]}, "value with tolerance, or min"),
        ({"target": [{**ANGLE, "station": 1.5}]}, "station must lie in 0..1"),
        ({"target": [{**ANGLE, "fixture": "pinned"}]}, "fixture goes with quantity force_N"),
        ({"target": [ANGLE], "vary": {"b_mm": [1.8, 1.2]}}, "lo 1.8 must be below hi 1.2"),
        ({"target": [ANGLE], "vary": {"n": [6, 8]}}, "not a continuous Design field"),
        ({"target": [ANGLE], "vary": {"b_mm": [1.2, 2.5]}}, "b = 2.5 mm must be less than g"),
        ({"target": [ANGLE], "hardness": ["70A", "99Z"]}, "hardness:"),
        ({"target": [ANGLE], "n": [9, 6]}, "n must be a whole number or [lo, hi]"),
        ({"target": [ANGLE], "colour": "red"}, "unknown key(s) colour"),
        ({"target": [ANGLE], "hardness": "70A", "vary": {"E_MPa": [4, 9]}}, "give one"),
    ],
)
def test_a_bad_target_file_is_one_clear_line(data, says):
    with pytest.raises(TargetError) as exc:
        parse_targets(data)
    assert says in str(exc.value) and "\n" not in str(exc.value)


def test_a_bad_target_file_exits_2_with_one_line_and_solves_nothing(tmp_path, capsys):
    f = write(tmp_path / "t.toml", '[[target]]\nquantity = "angle_deg"\nat_kPa = 50\nmax = 3\n')
    out = tmp_path / "d.toml"
    assert cli.main(["design", str(f), "--json", "--out", str(out)]) == 2
    cap = capsys.readouterr()
    assert cap.out == "" and not out.exists()
    assert cap.err.count("\n") == 1 and "above the 30 kPa limit" in cap.err
    assert cli.main(["design", str(tmp_path / "missing.toml")]) == 2
    assert "does not exist" in capsys.readouterr().err
    write(f, "[[target]\n")
    assert cli.main(["design", str(f)]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_targets_miss_in_units_of_their_tolerance_and_limits_are_hard():
    spec = parse_targets(
        {
            "max_stretch": 2.0,
            "target": [ANGLE, {"quantity": "angle_deg", "at_kPa": 10, "station": 0.5, "max": 2}],
        }
    )
    t_val, t_max = spec.targets
    assert t_val.residual(10.4) == pytest.approx(0.8) and t_val.meets(10.4)
    assert t_val.residual(9.0) == pytest.approx(-2.0) and not t_val.meets(9.0)
    assert t_max.residual(1.9) == 0.0 and t_max.residual(3.0) == pytest.approx(1.0)  # 1 deg floor
    assert t_val.margin(10.4) == pytest.approx(0.1) and t_max.margin(3.0) == pytest.approx(-1.0)
    pred = {"values": [10.1, 1.0], "max_stretch": 2.1, "max_beam_strain": 0.2, "design": {}}
    assert not meets_all(pred, spec.targets, spec.limits)  # stretch 2.1 over the hard 2.0
    assert residuals(pred, spec.targets, spec.limits)[-1] == pytest.approx(1.0)  # 5 % units
    assert meets_all({**pred, "max_stretch": 1.9}, spec.targets, spec.limits)


def test_the_trust_report_flags_what_the_materials_were_not_tested_for():
    # the design: stretch 4.09 (README doubts 2.3, Ecoflex tested to 6), strain 0.95
    r = trust_report(4.09, 0.95, {"max_stretch": 4.0})
    assert r["stretch"]["exceeds_limit"] and len(r["stretch"]["flags"]) == 1
    assert "README" in r["stretch"]["flags"][0]
    assert "5 %" in r["beam_strain"]["flags"][0]
    r = trust_report(6.5, 0.04)
    assert any("tested" in f for f in r["stretch"]["flags"]) and r["beam_strain"]["flags"] == []
    assert trust_report(1.5, 0.01)["stretch"]["flags"] == []


# --------------------------------------------------------------------------- layouts, stations


def test_the_layout_family_and_its_rotation():
    fam = dict(layout_family(8, 16))
    assert fam["whole"] == ("N" * 8 + "P" * 8,) * 8
    lower = fam["lower-half/P"]  # rows top first: the top four straight (all P)
    assert lower[:4] == ("P" * 16,) * 4 and lower[4:] == ("N" * 8 + "P" * 8,) * 4
    assert rotated(("NNPP",), 1) == ("PNNP",) and rotated(("NNPP",), 4) == ("NNPP",)
    assert len(fam) == 14 and len(set(fam.values())) == 14


@pytest.fixture(scope="module")
def uniform_path():
    return solve_path(Design(n=8), [0, 5])


def test_stations_of_a_uniform_actuator_are_mirror_symmetric(uniform_path):
    st = station_angles(uniform_path, 1)
    tip = uniform_path.points[1].angle_deg
    assert [s["s"] for s in st] == pytest.approx([j / 8 for j in range(9)])
    assert st[0]["angle_deg"] == pytest.approx(0.0, abs=1e-9) and st[-1]["angle_deg"] == tip
    assert all(b["angle_deg"] > a["angle_deg"] for a, b in zip(st, st[1:]))
    # both ends rigid caps, every ring alike: the middle ring turns by half the tip angle
    assert st[4]["angle_deg"] == pytest.approx(tip / 2, rel=2e-3)
    # and the top cap's own ring plane gives the tip angle (not just copied): ring 7 vs 1
    assert tip - st[7]["angle_deg"] == pytest.approx(st[1]["angle_deg"], rel=2e-2)
    assert angle_at_station(st, 0.5) == st[4]["angle_deg"]


def test_a_bend_in_the_lower_half_leaves_the_upper_half_straight():
    lay = dict(layout_family(8, 16))["lower-half/P"]
    res = solve_path(Design(n=8, layout=lay), [0, 5])
    st = station_angles(res, 1)
    mid, tip = angle_at_station(st, 0.5), st[-1]["angle_deg"]
    assert mid > 1.0 and abs(tip - mid) < 0.05 * mid


def test_a_map_turned_by_four_cells_bends_a_quarter_turn_further(uniform_path):
    base = uniform_path.points[1].tip_mm
    turned = solve_path(Design(n=8, layout=rotated(("N" * 8 + "P" * 8,) * 8, 4)), [0, 5])
    d0, d1 = direction_deg(base), direction_deg(turned.points[1].tip_mm)
    assert d0 == pytest.approx(270.0, abs=0.5)  # NPR on +y: it bends toward -y
    assert (d1 - d0) % 360 == pytest.approx(90.0, abs=0.5)


def test_simulate_json_has_the_angle_at_every_ring(capsys):
    assert cli.main(["simulate", "--n", "6", "--pressures", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    for p in doc["points"]:
        assert len(p["stations"]) == 7 and p["stations"][-1]["angle_deg"] == p["angle_deg"]


# --------------------------------------------------------------------------- the search


def test_a_target_made_from_a_known_design_is_found_again(tmp_path, capsys):
    truth_b = 1.48
    truth = solve_path(Design(n=8, b_mm=truth_b), [0, 5]).points[1].angle_deg
    f = write(
        tmp_path / "t.toml",
        'hardness = "70A"\nn = 8\n[vary]\nb_mm = [1.35, 1.65]\n'
        f'[[target]]\nquantity = "angle_deg"\nat_kPa = 5\nvalue = {truth:.6f}\ntolerance = 0.05\n',
    )
    out = tmp_path / "d.toml"
    assert cli.main(["design", str(f), "--json", "--workers", "1", "--out", str(out)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["meets"] and doc["verified"]["meets"]
    assert doc["verified"]["max_abs_difference"] < 0.02  # another load path, same equilibrium
    # the angle's slope is about -6 deg/mm here: 0.05 deg of tolerance is 0.01 mm of b
    assert doc["best"]["design"]["b_mm"] == pytest.approx(truth_b, abs=0.015)
    assert doc["evaluations"] <= 5  # 2 screening, at most 2 refining, 1 verifying
    again = Design.from_toml(out)  # what simulate --design reads
    assert again.b_mm == doc["best"]["design"]["b_mm"] and again.n == 8
    assert "meets every target" in out.read_text()


def test_an_impossible_target_exits_1_with_the_closest(tmp_path, capsys):
    f = write(
        tmp_path / "t.toml",
        'hardness = ["90A"]\nn = 8\n[[target]]\nquantity = "angle_deg"\nat_kPa = 5\nmin = 60\n',
    )
    assert cli.main(["design", str(f), "--json", "--workers", "1"]) == 1
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert not doc["meets"] and doc["missed"] == ["angle_deg at the tip at 5 kPa >= 60"]
    closest = doc["best"]["predicted"][0]["value"]
    assert 1.0 < closest < 10.0  # 90A bends 3.35 deg at 5 kPa (README table, n 8)
    assert "closest" in cap.err and "misses" in cap.err


def test_meeting_designs_rank_by_trust_the_others_by_miss():
    spec = parse_targets({"target": [{"quantity": "angle_deg", "at_kPa": 5, "min": 2.0}]})
    t, lim = spec.targets, spec.limits

    def pred(angle, stretch, strain):
        return {"values": [angle], "max_stretch": stretch, "max_beam_strain": strain}

    soft, stiff = pred(5.0, 1.2, 0.08), pred(3.3, 1.1, 0.04)  # both meet: stiff strains less
    near, far = pred(1.9, 1.0, 0.01), pred(0.5, 1.0, 0.01)  # both miss: near misses less
    order = sorted([far, soft, near, stiff], key=lambda p: rank_key(p, t, lim))
    assert order == [stiff, soft, near, far]
    assert trust_excess(stiff) == pytest.approx(0.8)  # 0.04 of the trusted 0.05 strain


def test_a_force_target_is_the_fixtures_blocking_force_at_its_pressure():
    spec = parse_targets(
        {"target": [{"quantity": "force_N", "at_kPa": 5, "fixture": "pinned", "min": 0.3}]}
    )
    fields = {k: v for k, v in Design().to_dict().items() if k not in DERIVED}
    pred = evaluate(fields, spec.targets, spec.limits)
    assert pred["values"][0] == pytest.approx(0.44, abs=0.006)  # README table: pinned, 5 kPa
    assert meets_all(pred, spec.targets, spec.limits)


def test_the_base_and_a_layout_file_are_read_relative_to_the_target_file(tmp_path):
    write(tmp_path / "fitted.toml", "[design]\nb_mm = 1.45\nn = 6\n")
    write(tmp_path / "map.txt", "# top row first\n" + ("N" * 8 + "P" * 8 + "\n") * 6)
    spec = parse_targets({"base": "fitted.toml", "layout": "map.txt", "target": [ANGLE]}, tmp_path)
    assert spec.base["b_mm"] == 1.45 and spec.n_values == [6]
    assert spec.layout == ("N" * 8 + "P" * 8,) * 6
    with pytest.raises(TargetError, match="n must be fixed at that"):
        parse_targets({"n": [6, 8], "layout": "map.txt", "target": [ANGLE]}, tmp_path)
    with pytest.raises(TargetError, match="base: cannot read design file"):
        parse_targets({"base": "none.toml", "target": [ANGLE]}, tmp_path)
