"""Small hand-made study run folders (two specimens, ramps of three cycles and block runs)
and a band document for them: tests/test_study_report.py computes their statistics by hand,
tests/test_report_browser.py opens their study page in Chromium."""

from __future__ import annotations

import csv
import json
from pathlib import Path


def _design():
    return {
        "L_mm": 80.0, "R_mm": 15.0, "m": 16, "n": 8, "T_mm": 2.2, "b_mm": 1.57, "t_mm": 2.0,
        "g_mm": 2.0, "mu_MPa": 0.05, "E_MPa": 7.02, "nu": 0.33, "layout": "half",
    }  # fmt: skip


CYCLES = {
    "A": [([(0, 0), (10, 9), (20, 20)], [(10, 12), (0, 1)]),
          ([(10, 11), (20, 22)], [(10, 13), (0, 1)]),
          ([(10, 12), (20, 23)], [(10, 14), (0, 2)])],
    "B": [([(0, 0), (10, 8), (20, 18)], [(10, 11), (0, 1)]),
          ([(10, 10), (20, 21)], [(10, 12), (0, 1)]),
          ([(10, 10), (20, 20)], [(10, 11.5), (0, 1)])],
}  # fmt: skip
FORCE = {"A": {10: 1.0, 20: 2.0}, "B": {10: 1.2, 20: 2.4}}


def write_run(root: Path, name: str, specimen: str, kind: str, start: str, steps) -> Path:
    from rig.runs import STEP_COLUMNS

    run = root / name
    run.mkdir(parents=True)
    manifest = {
        "schema_version": 1, "run_id": name, "kind": kind, "status": "complete",
        "started_utc": start, "design": _design(), "meta": {"specimen_id": specimen},
        "rig": {"kind": "bench"},
    }  # fmt: skip
    (run / "manifest.json").write_text(json.dumps(manifest))
    with (run / "steps.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=STEP_COLUMNS)
        w.writeheader()
        for i, s in enumerate(steps):
            row = {k: "" for k in STEP_COLUMNS}
            row.update(step=i, setpoint_kPa=s["sp"], calibrator_kPa=s["sp"], settled=1)
            row.update(cycle=s["cycle"], direction=s["dir"], phase="test")
            if "angle" in s:
                row.update(angle_deg=s["angle"], angle_ok=1)
            else:
                row.update(angle_ok=0, force_N=s["force"])
            w.writerow(row)
    (run / "samples.csv").write_text("t_s,step,setpoint_kPa\n")
    return run


def make_study(root: Path) -> list[Path]:
    dirs = []
    for k, spec in enumerate("AB"):
        steps = []
        for c, (up, down) in enumerate(CYCLES[spec]):
            steps += [{"sp": p, "cycle": c, "dir": "up", "angle": a} for p, a in up]
            steps += [{"sp": p, "cycle": c, "dir": "down", "angle": a} for p, a in down]
        dirs.append(write_run(root, f"ramp-{spec}", spec, "ramp", f"2026-12-1{k}T10:00:00Z", steps))
        block = [{"sp": 0, "cycle": 0, "dir": "up", "force": 0.0}]
        block += [{"sp": p, "cycle": 0, "dir": "up", "force": f} for p, f in FORCE[spec].items()]
        dirs.append(
            write_run(root, f"block-{spec}", spec, "block", f"2026-12-1{k}T11:00:00Z", block)
        )
    return dirs


BAND = {  # a `softbend simulate --band --json` document for the design (made-up numbers)
    "design": _design(),
    "method": "surrogate",
    "band": [
        {"pressure_kPa": 10.0, "nominal": 10.5, "p05": 9.0, "p50": 10.5, "p95": 12.0},
        {"pressure_kPa": 20.0, "nominal": 19.5, "p05": 18.0, "p50": 19.5, "p95": 21.0},
    ],
    "force_band": [
        {"pressure_kPa": 10.0, "nominal": 1.1, "p05": 1.0, "p50": 1.1, "p95": 1.2},
        {"pressure_kPa": 20.0, "nominal": 2.2, "p05": 2.0, "p50": 2.2, "p95": 2.4},
    ],
}
