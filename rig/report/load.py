"""Read run folders (the schema of CONTRACTS.md) into plain pandas/json for the report.

Tolerant by design: a run that crashed may have a truncated last CSV line, an empty
steps.csv, no frames/ or no events.log. What is absent is recorded in `Run.missing`
rather than raised; only a folder without a readable manifest.json is refused.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from rig.errors import BadInput

SAMPLE_COLUMNS = [
    "t_s",
    "step",
    "setpoint_kPa",
    "command_counts",
    "valve_monitor_kPa",
    "calibrator_kPa",
    "force_N",
    "state",
    "faults",
]
STEP_COLUMNS = [
    "step",
    "cycle",
    "direction",
    "setpoint_kPa",
    "valve_monitor_kPa",
    "calibrator_kPa",
    "calibrator_std_kPa",
    "angle_deg",
    "angle_ok",
    "force_N",
    "settled",
    "t_start_s",
    "t_end_s",
    "frame",
]
_NUMERIC_SAMPLES = [
    "t_s",
    "step",
    "setpoint_kPa",
    "command_counts",
    "valve_monitor_kPa",
    "calibrator_kPa",
    "force_N",
]
_NUMERIC_STEPS = [
    "step",
    "cycle",
    "setpoint_kPa",
    "valve_monitor_kPa",
    "calibrator_kPa",
    "calibrator_std_kPa",
    "angle_deg",
    "force_N",
    "t_start_s",
    "t_end_s",
]
_TRUE = {"1", "true", "yes", "y", "t", "ok"}


@dataclass
class Event:
    time: str
    level: str
    message: str

    @property
    def is_problem(self) -> bool:
        return self.level.upper() in {"WARNING", "WARN", "ERROR", "FAULT", "CRITICAL", "ABORT"}


@dataclass
class Run:
    path: Path
    manifest: dict
    samples: pd.DataFrame
    steps: pd.DataFrame
    events: list[Event]
    notes: list[str] = field(default_factory=list)  # problems met while reading

    @property
    def run_id(self) -> str:
        return str(self.manifest.get("run_id") or self.path.name)

    @property
    def status(self) -> str:
        return str(self.manifest.get("status") or "unknown")

    @property
    def aborted(self) -> bool:
        return self.status == "aborted"

    @property
    def design(self) -> dict:
        d = self.manifest.get("design")
        return d if isinstance(d, dict) else {}


def _read_csv(path: Path, columns: list[str], numeric: list[str], notes: list[str]):
    if not path.is_file():
        notes.append(f"{path.name} is missing")
        return pd.DataFrame({c: pd.Series(dtype=float) for c in columns})
    try:
        df = pd.read_csv(
            path, dtype=str, keep_default_na=False, on_bad_lines="skip", engine="python"
        )
    except pd.errors.EmptyDataError:
        df = pd.DataFrame({c: pd.Series(dtype=str) for c in columns})
    except Exception as exc:  # a mangled file still gives a report that says so
        notes.append(f"{path.name} could not be read: {exc}")
        df = pd.DataFrame({c: pd.Series(dtype=str) for c in columns})
    df.columns = [str(c).strip() for c in df.columns]
    for c in columns:
        if c not in df.columns:
            df[c] = ""
    for c in numeric:
        df[c] = pd.to_numeric(df[c].astype(str).str.strip().replace("", np.nan), errors="coerce")
    # a crash can leave a half-written last line: drop rows whose time is unreadable
    if "t_s" in numeric and len(df):
        bad = df["t_s"].isna()
        if bad.any():
            notes.append(f"{path.name}: {int(bad.sum())} unreadable row(s) skipped")
            df = df[~bad]
    return df.reset_index(drop=True)


def _truthy(series: pd.Series) -> pd.Series:
    return series.astype(str).str.strip().str.lower().isin(_TRUE)


def read_events(path: Path) -> list[Event]:
    if not path.is_file():
        return []
    events = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if not line.strip():
            continue
        parts = line.split(maxsplit=2)
        if len(parts) == 3:
            events.append(Event(parts[0], parts[1].upper(), parts[2]))
        else:
            events.append(Event("", "INFO", line.strip()))
    return events


def load_run(path: str | Path) -> Run:
    """Read one run folder. Raises BadInput if it is not a run folder."""
    path = Path(path)
    manifest_path = path / "manifest.json"
    if not path.is_dir():
        raise BadInput(f"{path}: not a folder")
    if not manifest_path.is_file():
        raise BadInput(f"{path}: no manifest.json (not a run folder)")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInput(f"{manifest_path}: unreadable ({exc})") from None
    if not isinstance(manifest, dict):
        raise BadInput(f"{manifest_path}: not a JSON object")
    notes: list[str] = []
    samples = _read_csv(path / "samples.csv", SAMPLE_COLUMNS, _NUMERIC_SAMPLES, notes)
    steps = _read_csv(path / "steps.csv", STEP_COLUMNS, _NUMERIC_STEPS, [])
    if not (path / "steps.csv").is_file():
        notes.append("steps.csv is missing")
    steps = steps[steps["setpoint_kPa"].notna() | steps["angle_deg"].notna()]
    steps = steps.reset_index(drop=True)
    steps["angle_ok"] = _truthy(steps["angle_ok"]) & steps["angle_deg"].notna()
    blank_settled = steps["settled"].astype(str).str.strip() == ""
    steps["settled"] = _truthy(steps["settled"]) | blank_settled
    steps["direction"] = steps["direction"].astype(str).str.strip().str.lower()
    steps["frame"] = steps["frame"].astype(str).str.strip()
    for c in ("state", "faults"):
        samples[c] = samples[c].astype(str).str.strip()
    return Run(path, manifest, samples, steps, read_events(path / "events.log"), notes)


def finite(values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    return a[np.isfinite(a)]


def fmt(value, digits: int = 2, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    if isinstance(value, int | float | np.floating | np.integer):
        text = f"{float(value):.{digits}f}"
    else:
        text = str(value)
    return f"{text} {unit}".strip()
