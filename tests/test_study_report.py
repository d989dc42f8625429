"""The study report (rig/report/study.py, study_page.py): its statistics against numbers
computed by hand on two small specimens, the `groups` of `softbend report --json`, the CSV
beside it and the Python API giving the same numbers, bad input, and no s.d. of one.

The hand data (angles in deg; setpoints 0, 10, 20 kPa; each run: three cycles up and down):
specimen A: cycle 0 up 0/9/20 down 12/1; cycle 1 up 11/22 down 13/1; cycle 2 up 12/23 down 14/2
specimen B: cycle 0 up 0/8/18 down 11/1; cycle 1 up 10/21 down 12/1; cycle 2 up 10/20 down 11.5/1
(cycles 1 and 2 start from the previous cycle's last step, 0 kPa). Block runs: force at 10 and
20 kPa: A 1.0 and 2.0 N, B 1.2 and 2.4 N.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from _study_helpers import BAND, make_study


def approx(x):
    return pytest.approx(x, abs=2e-5)  # the JSON rounds to 5 decimals


ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def study_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    dirs = make_study(root / "runs")
    band = root / "band.json"
    band.write_text(json.dumps(BAND))
    return root, dirs, band


@pytest.fixture(scope="module")
def group(study_dirs):
    from rig import report

    _root, dirs, band = study_dirs
    doc = report.study_summary(dirs, band=str(band))
    assert len(doc["groups"]) == 1
    return doc["groups"][0], doc


def row(rows, p):
    return next(r for r in rows if r["pressure_kPa"] == p)


def test_the_branches_are_means_of_specimen_means_with_the_sample_sd(group):
    g, _ = group
    assert g["specimens"] == ["A", "B"] and g["cycles"] == 4 and g["first_cycles"] == 2
    r = row(g["angle"], 20.0)  # A (22 + 23) / 2 = 22.5, B (21 + 20) / 2 = 20.5
    assert r["mean"] == approx(21.5) and r["sd"] == approx(math.sqrt(2)) and r["n"] == 2
    r = row(g["angle"], 10.0)  # A 11.5, B 10
    assert r["mean"] == approx(10.75) and r["sd"] == approx(1.5 / math.sqrt(2))
    r = row(g["angle_first_cycle"], 20.0)  # 20 and 18
    assert r["mean"] == approx(19.0) and r["sd"] == approx(math.sqrt(2))
    r = row(g["angle_unloading"], 10.0)  # A (13 + 14) / 2, B (12 + 11.5) / 2
    assert r["mean"] == approx((13.5 + 11.75) / 2)


def test_hysteresis_per_cycle_as_area_and_mean_gap(group):
    g, _ = group
    # conditioned cycles A1, A2, B1, B2: gaps at 10 kPa 2, 2, 2, 1.5; areas by the trapezoid
    # on 0/10/20 kPa (gap 0 at the peak; at 0 kPa: 0, 1, 0, 0): 20, 25, 20, 15 deg kPa
    h = g["hysteresis_deg"]
    assert h["mean"] == approx(1.875) and h["sd"] == approx(0.25) and h["n"] == 4
    a = g["hysteresis_area_deg_kPa"]
    assert a["mean"] == approx(20.0) and a["sd"] == approx(math.sqrt(50 / 3))
    first = [c for c in g["hysteresis_per_cycle"] if c["first"]]
    assert [c["loop_area_deg_kPa"] for c in first] == approx([35.0, 35.0])


def test_first_cycle_softening_and_variance_components(group):
    g, _ = group
    s = g["first_cycle_softening"]  # A 22.5 - 20, B 20.5 - 18; 12.5 % and 13.89 %
    assert s["deg"]["mean"] == approx(2.5) and s["deg"]["sd"] == approx(0.0)
    assert s["pct"]["mean"] == approx((12.5 + 250 / 18) / 2)
    rep = g["repeatability"]  # at 20 kPa (no 25): A [22, 23], B [21, 20]
    assert rep["pressure_kPa"] == 20.0 and rep["specimens"] == 2 and rep["cycles"] == 4
    # MSW = (0.25 * 4) / (4 - 2) = 0.5; MSB = 2 (1 + 1) / 1 = 4; n0 = 2: (4 - 0.5) / 2
    assert rep["within_sd_deg"] == approx(math.sqrt(0.5))
    assert rep["between_sd_deg"] == approx(math.sqrt(1.75))


def test_force_and_the_band_verdicts(group):
    g, _ = group
    f = row(g["force"], 20.0)
    assert f["mean"] == approx(2.2) and f["sd"] == approx(0.4 / math.sqrt(2))
    assert g["force_inside_band"] is True  # 1.1 in [1.0, 1.2], 2.2 in [2.0, 2.4]
    assert g["inside_band"] is False  # 21.5 > 21.0 at 20 kPa; 10.75 in [9, 12]
    w = g["band_check"]["worst"]
    assert w["pressure_kPa"] == 20.0 and w["side"] == "above"
    assert w["by_deg"] == approx(0.5) and w["by_pct_of_width"] == approx(16.7)
    assert "Mullins" in g["band_check"]["reason"]


def test_statistics_with_too_few_data_say_so():
    from rig.report.study import mean_sd, variance_components

    one = mean_sd([3.0])
    assert one["mean"] == 3.0 and one["sd"] is None and "one value" in one["why"]
    vc = variance_components([[1.0, 2.0]])
    assert vc["between_sd_deg"] is None and "fewer than two specimens" in vc["why"]
    assert vc["within_sd_deg"] == approx(math.sqrt(0.5))


def test_the_cli_report_has_the_same_numbers_in_json_csv_and_html(study_dirs, group):
    root, dirs, band = study_dirs
    out = root / "rep" / "study.html"
    res = subprocess.run(
        [sys.executable, "-m", "rig", "report", *map(str, dirs), "--out", str(out),
         "--sim", "none", "--band", str(band), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=180,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    doc = json.loads(res.stdout)
    (g,) = doc["groups"]
    api, _ = group
    for key in ("angle", "hysteresis_deg", "repeatability", "inside_band", "force"):
        assert g[key] == api[key], key
    with open(doc["study_csv"], newline="") as f:
        rows = list(csv.DictReader(f))
    r = next(
        x for x in rows if x["quantity"] == "angle_loading_deg" and x["pressure_kPa"] == "20.0"
    )
    assert float(r["mean"]) == approx(21.5) and float(r["band_p95"]) == 21.0
    html = out.read_text()
    assert 'id="study"' in html and 'data-inside-band="false"' in html and "OUTSIDE" in html
    assert "within-specimen s.d. 0.707 deg" in html


def test_bad_study_input_is_one_line_and_exit_2(tmp_path, capsys):
    from rig.cli import main

    for args, why in [
        (["--campaign", "nope", "--data", str(tmp_path)], "no run folders"),
        ([], "give run folders, --campaign NAME or --specimen ID"),
        (["--campaign", "x", "--band", str(tmp_path / "missing.json")], "--band"),
    ]:
        assert main(["report", *args]) == 2
        err = capsys.readouterr().err
        assert why in err and len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())  # nothing written
