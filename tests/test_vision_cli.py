"""`softbend angle`, `calibrate-camera`, `markers` and `bench vision` wiring."""

from __future__ import annotations

import argparse
import csv
import json

import cv2
import pytest

from rig.cli import main
from vision.calibration import BoardSpec, synthetic_views
from vision.synth import CameraModel, render_frame


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    truth = {}
    for i, a in enumerate([0.0, 15.0, 30.0]):
        img, t = render_frame(a, seed=i, noise=3, mount_error_deg=1.5)
        cv2.imwrite(str(d / f"step{i:03d}.png"), img)
        truth[f"step{i:03d}.png"] = t.signed_angle_deg
    img, _ = render_frame(20.0, seed=7, occlude="tip")
    cv2.imwrite(str(d / "step009_hidden.png"), img)
    return d, truth


def run_cli(capsys, *argv):
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_angle_json_csv_overlay_zero(capsys, frames_dir, tmp_path):
    d, truth = frames_dir
    csv_path = tmp_path / "angles.csv"
    code, out, err = run_cli(
        capsys, "angle", str(d), "--json", "--zero", str(d / "step000.png"),
        "--csv", str(csv_path), "--overlay", str(tmp_path / "ov"),
    )  # fmt: skip
    assert code == 0, err
    rows = json.loads(out)  # exactly one JSON document on stdout
    assert len(rows) == 4
    for r in rows:
        for k in ("file", "frame", "t_s", "ok", "angle_deg", "signed_angle_deg", "method", "error"):
            assert k in r
    by = {r["file"].split("/")[-1]: r for r in rows}
    for name, t in truth.items():
        assert by[name]["ok"]
        assert by[name]["signed_angle_deg"] == pytest.approx(t, abs=0.1)  # zero removed 1.5 deg
        assert by[name]["frame"] is None and by[name]["t_s"] is None
    hidden = by["step009_hidden.png"]
    assert hidden["ok"] is False and hidden["angle_deg"] is None and "tip" in hidden["error"]
    with open(csv_path) as fh:
        got = list(csv.DictReader(fh))
    assert len(got) == 4 and got[0]["method"] == "aruco"
    assert len(list((tmp_path / "ov").glob("*.png"))) == 4


def test_angle_video_gives_frame_index_and_time(capsys, tmp_path):
    path = tmp_path / "ramp.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (1280, 720))
    if not w.isOpened():
        pytest.skip("no video writer in this OpenCV build")
    angles = [0.0, 4.0, 8.0]
    for i, a in enumerate(angles):
        w.write(render_frame(a, seed=i, noise=2)[0])
    w.release()
    code, out, err = run_cli(capsys, "angle", str(path), "--json")
    assert code == 0, err
    rows = json.loads(out)
    assert [r["frame"] for r in rows] == [0, 1, 2]
    assert rows[1]["t_s"] == pytest.approx(0.1, abs=1e-6)
    for r, a in zip(rows, angles):
        assert r["ok"], r["error"]
        assert r["signed_angle_deg"] == pytest.approx(-a, abs=0.15)  # MJPG artefacts


def test_angle_silhouette_method(capsys, frames_dir):
    d, truth = frames_dir
    code, out, _ = run_cli(
        capsys, "angle", str(d / "step002.png"), "--method", "silhouette", "--json"
    )
    assert code == 0
    (r,) = json.loads(out)
    assert r["ok"] and r["method"] == "silhouette"
    assert r["signed_angle_deg"] == pytest.approx(-30.0, abs=0.5)


def test_angle_bad_input_exit_2(capsys, tmp_path):
    code, out, err = run_cli(capsys, "angle", str(tmp_path / "nope.png"))
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    bad = tmp_path / "camera.json"
    bad.write_text("{}")
    img = tmp_path / "a.png"
    cv2.imwrite(str(img), render_frame(0.0)[0])
    code, _, err = run_cli(capsys, "angle", str(img), "--camera", str(bad))
    assert code == 2 and "camera" in err
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), render_frame(0.0, markers=False)[0])
    code, _, err = run_cli(capsys, "angle", str(img), "--zero", str(blank))
    assert code == 2 and "zero" in err


def test_calibrate_camera_then_angle(capsys, tmp_path):
    cam = CameraModel(dist=(-0.1, 0.04, 0.0, 0.0, 0.0))
    vdir = tmp_path / "views"
    vdir.mkdir()
    for i, v in enumerate(synthetic_views(cam, BoardSpec(), count=6, seed=2)):
        cv2.imwrite(str(vdir / f"b{i}.png"), v)
    out_json = tmp_path / "camera.json"
    code, out, err = run_cli(
        capsys, "calibrate-camera", str(vdir), "--out", str(out_json), "--json"
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["rms_px"] < 0.3
    assert doc["camera_matrix"][0][0] == pytest.approx(cam.focal_px, rel=0.02)
    saved = json.loads(out_json.read_text())
    assert saved["image_size"] == [1280, 720]
    img, truth = render_frame(25.0, camera=cam, seed=4)
    p = tmp_path / "f.png"
    cv2.imwrite(str(p), img)
    code, out, _ = run_cli(capsys, "angle", str(p), "--camera", str(out_json), "--json")
    (r,) = json.loads(out)
    assert r["ok"] and r["signed_angle_deg"] == pytest.approx(truth.signed_angle_deg, abs=0.1)


def test_calibrate_camera_without_board_fails_1(capsys, tmp_path):
    for i in range(4):
        cv2.imwrite(str(tmp_path / f"x{i}.png"), render_frame(10.0 * i)[0])
    code, out, err = run_cli(
        capsys, "calibrate-camera", str(tmp_path), "--out", str(tmp_path / "c.json")
    )
    assert code == 1 and "board" in err
    code, _, _ = run_cli(capsys, "calibrate-camera", str(tmp_path), "--squares", "2x9")
    assert code == 2


def test_markers_sheet_true_size(capsys, tmp_path):
    out = tmp_path / "sheet.png"
    code, stdout, err = run_cli(
        capsys, "markers", "--out", str(out), "--marker-mm", "25", "--dpi", "200", "--json"
    )
    assert code == 0, err
    assert json.loads(stdout)["ids"] == [0, 1]
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert abs(img.shape[0] - 297 / 25.4 * 200) < 2  # A4 at 200 dpi
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(img)
    assert sorted(ids.ravel().tolist()) == [0, 1]
    for c in corners:
        side = cv2.norm(c[0][0] - c[0][1])
        assert side == pytest.approx(25 / 25.4 * 200, rel=0.015)  # true size at 200 dpi
    pdf = tmp_path / "sheet.pdf"
    code, _, _ = run_cli(capsys, "markers", "--out", str(pdf), "--board", "charuco")
    assert code == 0 and pdf.read_bytes()[:4] == b"%PDF"
    code, _, err = run_cli(capsys, "markers", "--out", str(pdf), "--ids", "0,99")
    assert code == 2


def test_bench_vision_arguments():
    from vision import bench

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    args = p.parse_args(["--quick"])
    assert args.quick and args.frames >= 200
    stats = bench._stats([0.1, -0.3])
    assert stats["mean_deg"] == pytest.approx(0.2) and stats["max_deg"] == pytest.approx(0.3)
