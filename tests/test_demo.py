"""`softbend demo` end to end (a shorter ramp, the same code path)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rig.runs import read_run

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_demo_writes_both_runs_and_the_report(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rig",
            "demo",
            "--out",
            str(out),
            "--peak",
            "10",
            "--step",
            "5",
            # the operator's default firmware (simavr where installed): the emulator lives in
            # the host process, behind a pty, and stalls with it on a loaded machine
            "--backend",
            "auto",
            "--quiet",
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)  # exactly one JSON document on stdout
    ramp = read_run(doc["runs"]["ramp"]["run_dir"])
    block = read_run(doc["runs"]["block"]["run_dir"])
    assert ramp.status == block.status == "complete"
    assert list(ramp.steps["setpoint_kPa"]) == [0, 5, 10, 5, 0]
    assert ramp.steps["angle_ok"].all()  # vision measured every step's frame
    assert all((ramp.path / f).is_file() for f in ramp.steps["frame"])
    assert block.steps["force_N"].iloc[-1] > block.steps["force_N"].iloc[0]
    assert ramp.manifest["design"] and ramp.manifest["firmware"]["device"] == "softbend"
    report = Path(doc["report"])
    assert report.is_file() and report.parent == out
    assert f"report: {report}" in r.stderr
    # the honest twin: a specimen of its own, labelled, and a real deviation
    for run in (ramp, block):
        assert run.manifest["virtual"] is True
        assert run.manifest["specimen"]["design"] != run.manifest["design"]
        assert run.manifest["specimen"]["seed"] == 0
    html = report.read_text()
    assert html.count('class="virtual"') == 3  # the page and both runs
    summary = json.loads(report.with_name("report_summary.json").read_text())
    rows = {r["kind"]: r for r in summary["runs"]}
    assert rows["ramp"]["mean_abs_dev_pct"] > 1.0  # not the prediction by construction
    assert rows["ramp"]["tip_free"] and rows["ramp"]["max_force_N"] is None
    assert doc["deviation"] and "mean |dev|" in doc["deviation"][0]


def test_summary_figure_fallback(tmp_path):
    """Without the report package the demo draws angle and force against pressure."""
    import numpy as np

    from rig.commands.demo import summary_figure, write_prediction
    from rig.prediction import paper_line
    from rig.runs import RunWriter

    pred = paper_line(np.arange(0.0, 30.1, 5.0))
    dirs = []
    for kind in ("ramp", "block"):
        with RunWriter(tmp_path, kind) as w:
            for i, (p, d) in enumerate([(0, "up"), (10, "up"), (20, "up"), (10, "down")]):
                w.step(
                    {
                        "step": i,
                        "cycle": 0,
                        "direction": d,
                        "setpoint_kPa": p,
                        "calibrator_kPa": p + 0.1,
                        "angle_deg": pred.angle_at(p),
                        "force_N": pred.force_at(p) if kind == "block" else 0.0,
                    }
                )
        dirs.append(w.path)
    png = summary_figure(dirs, tmp_path / "summary.png", pred)
    assert png.is_file() and png.stat().st_size > 10_000
    doc = json.loads(write_prediction(pred, tmp_path / "p.json").read_text())
    assert doc["points"][1] == {"pressure_kPa": 5.0, "angle_deg": pytest.approx(34 / 25 * 5 * 1.01)}
    assert doc["blocking_force"][5]["force_N"] == pytest.approx(1.3)


def test_demo_stops_with_one_line_when_the_prediction_cannot_be_computed(
    tmp_path, monkeypatch, capsys
):
    """No simulator, no made-up numbers: the demo ends before any run, exit 1, one line."""
    from rig import cli

    parser = cli.build_parser()  # the commands register before the simulator goes missing
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    monkeypatch.delenv("SOFTBEND_VIRTUAL_PREDICTION", raising=False)
    monkeypatch.setitem(sys.modules, "simulator", None)  # `import simulator` fails
    out = tmp_path / "demo"
    rc = cli.main(["demo", "--out", str(out), "--backend", "twin", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1
    assert err[-1].startswith("softbend demo: failed: no prediction: the simulator does not")
    assert "--paper-line" in err[-1]
    assert not out.exists()  # nothing written


def _fake_path(points):
    from types import SimpleNamespace

    pts = [SimpleNamespace(pressure_kPa=p, angle_deg=a) for p, a in points]
    return SimpleNamespace(
        points=pts, reason="test: diverged", converged=False, last_converged_kPa=None
    )


@pytest.mark.parametrize("failure", ["path", "force"])
def test_predict_raises_instead_of_substituting_the_paper_line(tmp_path, monkeypatch, failure):
    import concurrent.futures

    import simulator
    from rig.prediction import PredictionFailed, predict

    monkeypatch.delenv("SOFTBEND_VIRTUAL_PREDICTION", raising=False)
    monkeypatch.setenv("SOFTBEND_CACHE", str(tmp_path))

    def no_pool(*a, **kw):  # solve in this process, where the fakes below apply
        raise OSError("no second process in this test")

    def force_fails(design, pressures):
        raise RuntimeError("blocking force diverged")

    monkeypatch.setattr(concurrent.futures, "ProcessPoolExecutor", no_pool, raising=False)
    monkeypatch.setattr(simulator, "blocking_force", force_fails)
    if failure == "path":
        monkeypatch.setattr(simulator, "solve_path", lambda *a, **kw: _fake_path([(0.0, 0.0)]))
        match = r"path did not converge \(test: diverged\)"
    else:
        good = [(0.0, 0.0), (5.0, 6.0), (10.0, 12.0)]
        monkeypatch.setattr(simulator, "solve_path", lambda *a, **kw: _fake_path(good))
        match = r"blocking force failed \(RuntimeError: blocking force diverged\)"
    with pytest.raises(PredictionFailed, match=match):
        predict(None)
    assert not list(tmp_path.glob("prediction-*.npz"))  # nothing cached


def test_paper_line_banner_only_for_paper_line_runs():
    from types import SimpleNamespace

    from rig.report.report import paper_line_banner

    def run(source):
        return SimpleNamespace(run_id="r1", manifest={"rig": {"prediction": {"source": source}}})

    assert paper_line_banner([run("simulator"), run("simulator (cached)")]) == ""
    banner = paper_line_banner([run("paper line (asked for with --paper-line)")])
    assert 'class="banner paper-line"' in banner and "not a simulation" in banner
    assert "asked for with --paper-line" in banner


def test_demo_paper_line_is_asked_for_and_the_report_says_so(tmp_path):
    import os

    out = tmp_path / "demo"
    env = {k: v for k, v in os.environ.items() if k != "SOFTBEND_VIRTUAL_PREDICTION"}
    r = subprocess.run(
        [sys.executable, "-m", "rig", "demo", "--paper-line", "--out", str(out)]
        + ["--peak", "5", "--step", "5", "--backend", "twin", "--quiet", "--json"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    doc = json.loads(r.stdout)
    assert doc["prediction"]["source"] == "paper line (asked for with --paper-line)"
    assert doc["prediction"]["angle_at_25kPa_deg"] == pytest.approx(34 * 1.05, abs=0.01)
    html = Path(doc["report"]).read_text(encoding="utf-8")
    assert 'class="banner paper-line"' in html and "not a simulation" in html
