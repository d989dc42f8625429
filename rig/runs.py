"""Crash-safe run folders (schema version 1, documented in rig/README.md).

(About 870 lines, over the 600 goal: the writer and the reader of one schema stay in one
module so that they cannot drift apart; the disk-space rules are rig/run_space.py. To split
next: the reader (Run, read_run, recover_runs) into a module of its own.)

A run is a folder written while the run goes on:

    RUN/manifest.json   replaced atomically (write a temp file, fsync, rename)
    RUN/samples.csv     time series, appended; flushed and fsync'ed at least once a second
    RUN/steps.csv       one row per quasi-static step, flushed and fsync'ed per row
    RUN/frames/         images taken at steps: step003_t0012.345s.png
    RUN/events.log      "<UTC ISO time> <LEVEL> <message>" per line, fsync'ed per line

After a kill -9 of the host everything but the last second of samples reads back, and
`read_run` (which every softbend command uses to open a run) marks a run whose manifest
still says "running" but whose host process is gone as "aborted" (in memory only, with a
RunFolderWarning, when the folder cannot be written: read-only mount, full disk).

Times (every *_s column) are written with TIME_FORMAT (0.1 ms) at any run length; other
floats with 6 significant digits. A full disk: RunWriter refuses a plan that cannot fit
before the folder is made (check_space -> NotEnoughSpace, a RunFailed); a write that finds
the disk full mid-run raises DiskFull (an OSError naming the file system), keeps every whole
row, and the final manifest is written in the room of a reserve file made at the start.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import socket
import subprocess
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from rig import run_space
from rig.errors import RunFailed
from rig.run_space import (  # noqa: F401  (the public names stay importable from here)
    DEFAULT_FRAME_SIZE,
    DISK_ERRNOS,
    EVENT_BYTES_PER_STEP,
    RESERVE_MIN_BYTES,
    RESERVE_NAME,
    SAMPLE_ROW_BYTES,
    SPACE_MARGIN,
    STEP_ROW_BYTES,
    DiskFull,
    NotEnoughSpace,
    _check_writable,
    _is_full,
    _write_all,
    disk_full_error,
    frame_bytes_of,
    free_bytes,
    human_bytes,
    mount_of,
    reserve_bytes,
)

SCHEMA_VERSION = 1


def _plan_object(plan):
    """A rig.plans.Plan from a Plan or its to_dict(); None when it is not a plan."""
    from dataclasses import fields

    from rig.plans import Plan

    if plan is None or isinstance(plan, Plan):
        return plan
    if not isinstance(plan, dict) or not plan:
        return None
    try:
        names = {f.name for f in fields(Plan)}
        return Plan.from_dict({k: v for k, v in plan.items() if k in names or k == "kind"})
    except Exception:
        return None


def estimate_run_bytes(plan, **kw) -> dict:
    """rig.run_space.estimate_run_bytes of a Plan or its to_dict()."""
    return run_space.estimate_run_bytes(_plan_object(plan), **kw)


def check_space(parent, plan, **kw) -> dict:
    """rig.run_space.check_space of a Plan or its to_dict() (NotEnoughSpace when it cannot fit)."""
    return run_space.check_space(parent, _plan_object(plan), **kw)


def run_kinds() -> tuple:
    """The kinds a run folder may be: those rig.kinds registered (a new kind of test needs no
    edit here)."""
    from rig.kinds import KINDS

    return tuple(KINDS)


STATUSES = ("running", "complete", "aborted")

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
    # added in place (schema 1: additive); old folders read back with these columns empty
    "frame_exposed_s",  # run time (s) when the step's frame was exposed (camera's stamp)
    "calibrator_n",  # distinct calibrator readings in the step's settle window
    "phase",  # "precondition" (a precondition kind's steps) | "test"; old folders: "test"
]
FLUSH_INTERVAL_S = 0.5  # samples.csv is fsync'ed at least this often (contract: 1 s)
TIME_FORMAT = ".4f"  # every *_s column: 0.1 ms at any run length (.6g lost it after 2.8 h)


def utc_now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data: dict, *, indent: int | None = 2) -> None:
    """Write `data` to `path` so that a reader sees either the old or the new file, whole.

    On any failure the temp file is removed and the old file is left as it was; a full
    disk is a DiskFull naming the file system."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    text = json.dumps(data, indent=indent, sort_keys=False, default=_json_default) + "\n"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            _write_all(fd, text.encode("utf-8"))
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, DiskFull) and _is_full(exc):
            raise disk_full_error(path.parent, path.name) from exc
        raise
    _fsync_dir(path.parent)


# -- disk space ------------------------------------------------------------------------------
class _AppendFile:
    """An append-only file written with whole-row writes: a write that fails (full disk) is
    cut back to the last whole row, so the file never ends in a half row."""

    def __init__(self, path: Path):
        self.path = path
        self.name = path.name
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        self.size = os.fstat(self.fd).st_size

    def write(self, data: bytes) -> None:
        try:
            _write_all(self.fd, data)
        except OSError:
            try:
                os.ftruncate(self.fd, self.size)
            except OSError:
                pass
            raise
        self.size += len(data)

    def fsync(self) -> None:
        os.fsync(self.fd)

    def close(self) -> None:
        if self.fd >= 0:
            try:
                os.close(self.fd)
            finally:
                self.fd = -1


def _json_default(obj):
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, set | tuple):
        return list(obj)
    return repr(obj)


def git_revision(repo: Path | None = None) -> str | None:
    repo = repo or Path(__file__).resolve().parent.parent
    try:
        out = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    rev = out.stdout.strip()
    if out.returncode != 0 or not rev:
        return None
    dirty = subprocess.run(
        ["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
        capture_output=True,
        text=True,
        timeout=5,
    )
    return rev + ("-dirty" if dirty.stdout.strip() else "")


def software_info() -> dict:
    from rig import __version__

    return {"version": __version__, "git_revision": git_revision()}


def _proc_start_ticks(pid: int) -> int | None:
    """Start time of process `pid` (clock ticks since boot), to tell a reused pid apart."""
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            text = fh.read()
    except OSError:
        return None
    try:
        return int(text.rsplit(")", 1)[1].split()[19])
    except (IndexError, ValueError):
        return None


def host_info() -> dict:
    pid = os.getpid()
    return {"hostname": socket.gethostname(), "pid": pid, "pid_start": _proc_start_ticks(pid)}


def process_alive(host: dict) -> bool:
    """Is the process recorded in a manifest's "host" block still the one that writes?"""
    if not host or host.get("hostname") != socket.gethostname():
        return True  # another machine: cannot tell, leave it alone
    pid = host.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    start = host.get("pid_start")
    if start is not None:
        now = _proc_start_ticks(pid)
        if now is not None and now != start:
            return False  # the pid was reused by another process
        # a zombie still has a /proc entry: treat it as gone
        try:
            with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
                state = fh.read().rsplit(")", 1)[1].split()[0]
            if state in ("Z", "X"):
                return False
        except (OSError, IndexError):
            pass
    return True


class RunWriter:
    """Writes one run folder. Use as a context manager; an exception aborts the run.

    w = RunWriter(parent_dir, kind="ramp", plan={...}, rig={...}, firmware={...}, ...)
    w.sample(t_s=..., step=..., ...)      # one row, fsync'ed every FLUSH_INTERVAL_S
    w.step({...})                         # steps.csv row, fsync'ed at once
    w.write_frame(step, t_s, image)       # frames/step003_t0012.345s.png -> relative path
    w.run_time(frame.t_exposed)           # a host monotonic time as run seconds (t_s clock)
    w.frame_path(step, t_s) -> Path       # where to save the frame of a step (yourself)
    w.event("WARNING", "...")
    w.update(calibration={...})           # merge into the manifest, rewritten atomically
    w.finish("complete") / w.finish("aborted", reason="...")

    Disk space: the constructor refuses (NotEnoughSpace, a RunFailed) a plan whose estimate
    (estimate_run_bytes) does not fit in the free space, before the folder is made, and
    pre-allocates RESERVE_NAME in the folder. A write that finds the disk full raises
    DiskFull (an OSError naming the file system and the file) once from sample / step /
    write_frame; the files keep every whole row written before it; later samples and events
    are counted as lost, manifest updates are kept in memory, and finish() frees the reserve
    and writes the final manifest (status aborted, the reason naming the full disk).
    """

    def __init__(
        self,
        parent: str | os.PathLike,
        kind: str,
        *,
        plan: dict | None = None,
        rig: dict | None = None,
        firmware: dict | None = None,
        calibration: dict | None = None,
        design: dict | None = None,
        run_id: str | None = None,
        extra: dict | None = None,
        frame_bytes: int | None = None,
        check_disk: bool = True,
    ):
        if kind not in run_kinds():
            raise ValueError(f"run kind must be one of {run_kinds()}, got {kind!r}")
        parent = Path(parent)
        parent.mkdir(parents=True, exist_ok=True)
        recover_runs(parent)
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        self.run_id = run_id or f"{kind}-{stamp}-{uuid.uuid4().hex[:6]}"
        self.path = parent / self.run_id
        self._lock = threading.RLock()
        self._t0 = time.monotonic()
        self.manifest: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "run_id": self.run_id,
            "kind": kind,
            "status": "running",
            "reason": None,
            "started_utc": utc_now_iso(),
            "ended_utc": None,
            "plan": plan or {},
            "rig": rig or {},
            "firmware": firmware or {},
            "calibration": calibration or {},
            "design": design or {},
            "software": software_info(),
            "host": host_info(),
            "counts": {"samples": 0, "steps": 0, "frames": 0, "events": 0},
        }
        if extra:
            self.manifest.update(extra)
        manifest_bytes = len(json.dumps(self.manifest, indent=2, default=_json_default)) + 512
        self.space: dict = {}
        _check_writable(parent)
        if check_disk:  # before anything is written (and before the runner arms the valve)
            self.space = check_space(
                parent, plan, frame_bytes=frame_bytes, rig=rig, manifest_bytes=manifest_bytes
            )
            self.manifest["disk"] = {
                "estimate_bytes": self.space["total"],
                "free_bytes_at_start": self.space["free"],
                "reserve_bytes": self.space["reserve"],
            }
        self._failed: OSError | None = None  # the write error that stopped the writing
        self._raise_pending = False  # the error has not reached a sample() caller yet
        self._held_events: list[str] = []
        self.closed = False
        try:
            self.path.mkdir(parents=False, exist_ok=False)
        except OSError as exc:
            if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
                raise RunFailed(f"cannot make a run folder in {parent}: {exc.strerror}") from exc
            if _is_full(exc):
                raise disk_full_error(parent, f"the new run folder {self.run_id}") from exc
            raise
        self._reserve = self.path / RESERVE_NAME
        try:
            (self.path / "frames").mkdir()
            self._make_reserve(reserve_bytes(manifest_bytes) if check_disk else 0)
            write_json_atomic(self.path / "manifest.json", self.manifest)
            self._samples = _AppendFile(self.path / "samples.csv")
            self._steps = _AppendFile(self.path / "steps.csv")
            self._events = _AppendFile(self.path / "events.log")
            self._samples.write((",".join(SAMPLE_COLUMNS) + "\n").encode())
            self._steps.write((",".join(STEP_COLUMNS) + "\n").encode())
            self._samples.fsync()
            self._steps.fsync()
        except OSError as exc:
            self._remove_unstarted()  # nothing of a run was written: leave no half folder
            if _is_full(exc) and not isinstance(exc, DiskFull):
                raise disk_full_error(parent, f"the new run folder {self.run_id}") from exc
            raise
        self._last_flush = time.monotonic()
        self._dirty = False
        self.event("INFO", f"run {self.run_id} started ({kind})")

    # -- disk --------------------------------------------------------------------------------
    def _remove_unstarted(self) -> None:
        import shutil

        for name in ("_samples", "_steps", "_events"):
            fh = getattr(self, name, None)
            if fh is not None:
                fh.close()
        shutil.rmtree(self.path, ignore_errors=True)

    def _make_reserve(self, size: int) -> None:
        if size <= 0:
            return
        fd = os.open(self._reserve, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            try:
                os.posix_fallocate(fd, 0, size)
            except OSError as exc:
                if _is_full(exc):
                    raise
                _write_all(fd, bytes(size))  # no fallocate here: real blocks of zeros
            os.fsync(fd)
        finally:
            os.close(fd)

    def _free_reserve(self) -> None:
        try:
            os.unlink(self._reserve)
        except FileNotFoundError:
            pass
        except OSError:
            pass

    def _fail(self, exc: OSError, what: str, raising: bool = True) -> OSError:
        """Record the write error that stops the writing; the error to raise. raising=False:
        the caller does not raise it, the next sample() / step() / write_frame() does."""
        if self._failed is None:
            err = exc
            if _is_full(exc) and not isinstance(exc, DiskFull):
                err = disk_full_error(self.path, what)
                err.__cause__ = exc
            self._failed = err
            self._raise_pending = not raising
            self.manifest["write_error"] = {
                "at_s": round(self.elapsed_s(), 3),
                "file": what,
                "error": str(err),
                "free_bytes": free_bytes(self.path),
            }
        return self._failed

    @property
    def failed(self) -> OSError | None:
        """The write error (DiskFull for a full disk) that stopped the writing, or None."""
        return self._failed

    def _lost(self, key: str) -> None:
        c = self.manifest["counts"]
        c[key] = c.get(key, 0) + 1

    # -- writing -------------------------------------------------------------------------
    @staticmethod
    def _row(columns, values: dict) -> str:
        buf = io.StringIO()
        cells = []
        for c in columns:
            v = values.get(c)
            if v is None:
                cells.append("")
            elif isinstance(v, bool):
                cells.append("1" if v else "0")
            elif isinstance(v, float):
                if v != v:
                    cells.append("")
                elif c.endswith("_s") and math.isfinite(v):
                    cells.append(format(v, TIME_FORMAT))  # times: fixed resolution
                else:
                    cells.append(f"{v:.6g}")
            else:
                cells.append(str(v))
        csv.writer(buf, lineterminator="\n").writerow(cells)
        return buf.getvalue()

    def elapsed_s(self) -> float:
        return time.monotonic() - self._t0

    def run_time(self, t_monotonic: float | None) -> float | None:
        """A host time.monotonic() value (e.g. Frame.t_exposed) as seconds since the run
        started (the clock of t_s, t_start_s, frame_exposed_s); None stays None."""
        return None if t_monotonic is None else t_monotonic - self._t0

    def sample(self, **values) -> None:
        """Append one samples.csv row (missing columns stay empty)."""
        with self._lock:
            if self.closed:
                return
            if self._failed is not None:
                self._lost("samples_lost")
                if self._raise_pending:
                    self._raise_pending = False
                    raise self._failed
                return
            values.setdefault("t_s", round(self.elapsed_s(), 4))
            try:
                self._samples.write(self._row(SAMPLE_COLUMNS, values).encode("utf-8"))
            except OSError as exc:
                self._lost("samples_lost")
                raise self._fail(exc, "samples.csv") from exc
            self.manifest["counts"]["samples"] += 1
            self._dirty = True
            self.maybe_flush()

    def maybe_flush(self, force: bool = False) -> None:
        with self._lock:
            if self.closed or self._failed is not None:
                return
            now = time.monotonic()
            if force or (self._dirty and now - self._last_flush >= FLUSH_INTERVAL_S):
                try:
                    self._samples.fsync()
                except OSError as exc:
                    raise self._fail(exc, "samples.csv") from exc
                self._last_flush = now
                self._dirty = False

    def step(self, row: dict) -> None:
        with self._lock:
            if self.closed:
                return
            if self._failed is not None:
                self._raise_pending = False
                raise self._failed
            try:
                self._steps.write(self._row(STEP_COLUMNS, row).encode("utf-8"))
                self._steps.fsync()
            except OSError as exc:
                raise self._fail(exc, "steps.csv") from exc
            self.manifest["counts"]["steps"] += 1
            self.maybe_flush(force=True)

    def _frame_name(self, step: int, t_s: float, ext: str) -> str:
        return f"step{step:03d}_t{t_s:08.3f}s.{ext}"

    def frame_path(self, step: int, t_s: float, ext: str = "png") -> Path:
        """frames/step003_t0012.345s.png (the name steps.csv's frame column refers to)."""
        with self._lock:
            self.manifest["counts"]["frames"] += 1
        return self.path / "frames" / self._frame_name(step, t_s, ext)

    def write_frame(self, step: int, t_s: float, image, ext: str = "png") -> str:
        """Encode `image` (BGR ndarray) and write frames/step003_t0012.345s.png; the path
        relative to the run folder (steps.csv's frame column). A full disk is a DiskFull
        naming the file system (never a bare "libpng error"); a half-written frame is
        removed. Written to a dot-named temp file and renamed: a reader sees whole frames."""
        import cv2

        ok, buf = cv2.imencode("." + ext, image)
        if not ok:
            raise ValueError(f"cannot encode the frame of step {step} as {ext}")
        data = buf.tobytes()
        name = self._frame_name(step, t_s, ext)
        path = self.path / "frames" / name
        with self._lock:
            if self._failed is not None:
                self._raise_pending = False
                raise self._failed
        tmp = path.with_name(f".{name}.tmp")
        try:  # outside the lock: a frame of megabytes does not hold up the samples
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            try:
                _write_all(fd, data)
            finally:
                os.close(fd)
            os.replace(tmp, path)
        except OSError as exc:
            try:
                os.unlink(tmp)
            except OSError:
                pass
            with self._lock:
                raise self._fail(exc, f"frames/{name}") from exc
        with self._lock:
            self.manifest["counts"]["frames"] += 1
        return f"frames/{name}"

    def relative(self, path: Path) -> str:
        return str(Path(path).relative_to(self.path))

    def event(self, level: str, message: str) -> None:
        """One events.log line. Never raises for a full disk (it is called from reader
        threads): the line is kept for finish() and the next sample() raises DiskFull."""
        message = " ".join(str(message).split())  # one line per event
        line = f"{utc_now_iso()} {level.upper()} {message}\n"
        with self._lock:
            if self.closed:
                return
            self.manifest["counts"]["events"] += 1
            if self._failed is not None:
                self._hold(line)
                return
            try:
                self._events.write(line.encode("utf-8"))
                self._events.fsync()
            except OSError as exc:
                self._fail(exc, "events.log", raising=False)
                self._hold(line)

    def _hold(self, line: str) -> None:
        if len(self._held_events) < 200:
            self._held_events.append(line)
        else:
            self._lost("events_lost")

    def update(self, **fields) -> None:
        """Merge top-level fields into the manifest and rewrite it atomically. After a write
        error (full disk) the fields are kept in memory for finish() and nothing raises."""
        with self._lock:
            for k, v in fields.items():
                if isinstance(v, dict) and isinstance(self.manifest.get(k), dict):
                    self.manifest[k].update(v)
                else:
                    self.manifest[k] = v
            if self._failed is not None:
                return
            try:
                write_json_atomic(self.path / "manifest.json", self.manifest)
            except OSError as exc:
                self._fail(exc, "manifest.json", raising=False)  # the next sample() raises

    def finish(self, status: str = "complete", reason: str | None = None) -> None:
        if status not in ("complete", "aborted"):
            raise ValueError(f"finish status must be complete or aborted, got {status!r}")
        with self._lock:
            if self.closed:
                return
            failed = self._failed
            if failed is not None and status == "complete":
                status, reason = "aborted", str(failed)  # data was lost: not complete
            if failed is not None and reason and str(failed) not in reason:
                reason = f"{reason} ({failed})"
            self.event(
                "INFO" if status == "complete" else "ERROR",
                f"run {status}" + (f": {reason}" if reason else ""),
            )
            if failed is None:
                try:
                    self.maybe_flush(force=True)
                except OSError:
                    failed = self._failed
            self.manifest["status"] = status
            self.manifest["reason"] = reason
            self.manifest["ended_utc"] = utc_now_iso()
            self.manifest["duration_s"] = round(self.elapsed_s(), 3)
            self._free_reserve()  # its room is for this manifest and the held events
            if self._failed is not None:
                self.manifest.setdefault("write_error", {})["held_events"] = len(self._held_events)
            try:
                self._write_final_manifest()
            finally:
                self._write_held_events()
                for fh in (self._samples, self._steps, self._events):
                    try:
                        fh.close()
                    except OSError:
                        pass
                self.closed = True

    def _write_final_manifest(self) -> None:
        path = self.path / "manifest.json"
        try:
            write_json_atomic(path, self.manifest)
            return
        except OSError as exc:
            if not _is_full(exc):
                raise
        write_json_atomic(path, self.manifest, indent=None)  # a third smaller; else raises

    def _write_held_events(self) -> None:
        if not self._held_events:
            return
        data = "".join(self._held_events).encode("utf-8")
        try:
            self._events.write(data)
            self._events.fsync()
            self._held_events.clear()
        except OSError:
            pass

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if not self.closed:
            if exc_type is None:
                self.finish("complete")
            elif issubclass(exc_type, KeyboardInterrupt):
                self.finish("aborted", "interrupted by the operator (Ctrl-C)")
            elif isinstance(exc, DiskFull):
                self.finish("aborted", str(exc))
            else:
                self.finish("aborted", f"{exc_type.__name__}: {exc}")
        return False


# -- reading ---------------------------------------------------------------------------------
@dataclass
class Run:
    path: Path
    manifest: dict
    samples: Any  # pandas.DataFrame
    steps: Any  # pandas.DataFrame
    events: list[str] = field(default_factory=list)
    recovered: bool = False  # True if read_run just marked a dead "running" run aborted
    warnings: list[str] = field(default_factory=list)  # e.g. repaired in memory only

    @property
    def repaired_in_memory(self) -> bool:
        """The run was marked aborted here, but the folder could not be written."""
        return bool(self.manifest.get("repaired_in_memory"))

    @property
    def status(self) -> str:
        return self.manifest.get("status", "unknown")

    @property
    def reason(self) -> str | None:
        return self.manifest.get("reason")


def _read_complete_lines(path: Path) -> str:
    """The file's text up to its last newline (a torn last line after a crash is dropped)."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return ""
    end = data.rfind(b"\n")
    if end < 0:
        return ""
    return data[: end + 1].decode("utf-8", errors="replace")


def _read_csv(path: Path, columns: list[str]):
    """The file's whole rows; a column of the schema the file lacks (a folder written before
    it was added, e.g. frame_exposed_s) is there, empty."""
    import pandas as pd

    text = _read_complete_lines(path)
    if not text.strip():
        return pd.DataFrame(columns=columns)
    df = pd.read_csv(io.StringIO(text), on_bad_lines="skip", dtype={"state": str, "faults": str})
    for c in columns:
        if c not in df.columns:
            df[c] = float("nan")
    return df


class RunFolderWarning(UserWarning):
    """A run folder was read but could not be repaired on disk (read-only, full)."""


def _in_memory_note(path: Path, manifest: dict) -> str:
    return (
        f"{path}: its host is gone; marked aborted in memory only, the folder cannot be "
        f"written ({manifest.get('repair_error')}) and still says running"
    )


def mark_aborted_if_dead(path: Path, manifest: dict, *, warn: bool = True) -> bool:
    """If the run says "running" but its host process is gone, mark it aborted. True if so.

    A folder that cannot be written (read-only mount, full disk) is repaired in `manifest`
    only: "repaired_in_memory": true and "repair_error" are set, a RunFolderWarning is
    issued (warn=True), and nothing raises."""
    if manifest.get("status") != "running":
        return False
    if process_alive(manifest.get("host") or {}):
        return False
    host = manifest.get("host") or {}
    manifest["status"] = "aborted"
    manifest["reason"] = (
        f"host process {host.get('pid')} is gone (killed or crashed); "
        "marked aborted when the run was next opened"
    )
    manifest["ended_utc"] = manifest.get("ended_utc") or None
    manifest["recovered_utc"] = utc_now_iso()
    try:
        os.unlink(path / RESERVE_NAME)  # the dead writer's reserve: room for this manifest
    except OSError:
        pass
    try:
        write_json_atomic(path / "manifest.json", manifest)
    except OSError as exc:
        # a read-only mount, a full disk, no permission: the run is dead all the same. Say
        # so in the manifest returned (never raise for what only a repair needed)
        why = exc.message if isinstance(exc, DiskFull) else (exc.strerror or str(exc))
        manifest["repaired_in_memory"] = True
        manifest["repair_error"] = why
        if warn:
            warnings.warn(RunFolderWarning(_in_memory_note(path, manifest)), stacklevel=2)
        return True
    try:
        with open(path / "events.log", "a", encoding="utf-8") as fh:
            # a torn last line would swallow ours: start on a fresh line
            data = (path / "events.log").read_bytes()
            if data and not data.endswith(b"\n"):
                fh.write("\n")
            fh.write(f"{utc_now_iso()} ERROR {manifest['reason']}\n")
    except OSError:
        pass
    return True


def check_manifest(manifest, where="manifest.json") -> None:
    """The keys every run's manifest has (schema version 1); ValueError in one line."""
    if not isinstance(manifest, dict):
        raise ValueError(f"{where}: not a JSON object (got {type(manifest).__name__})")
    version = manifest.get("schema_version")
    if version != SCHEMA_VERSION:
        raise ValueError(f"{where}: run schema version {version!r}, this softbend reads 1")
    for key, allowed in (("kind", run_kinds()), ("status", STATUSES)):
        if manifest.get(key) not in allowed:
            raise ValueError(
                f"{where}: {key} must be one of {', '.join(allowed)}, got {manifest.get(key)!r}"
            )
    if not isinstance(manifest.get("run_id"), str) or not manifest["run_id"]:
        raise ValueError(f"{where}: run_id is missing")


def read_run(path: str | os.PathLike, *, repair: bool = True) -> Run:
    """Read a run folder. With repair (the default) a dead "running" run is marked aborted."""
    path = Path(path)
    mpath = path / "manifest.json"
    if not mpath.is_file():
        raise FileNotFoundError(f"{path} is not a run folder (no manifest.json)")
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{mpath}: not UTF-8 text") from None
    check_manifest(manifest)
    recovered = mark_aborted_if_dead(path, manifest, warn=False) if repair else False
    notes = []
    if recovered and manifest.get("repaired_in_memory"):
        notes.append(_in_memory_note(path, manifest))
        warnings.warn(RunFolderWarning(notes[-1]), stacklevel=2)
    samples = _read_csv(path / "samples.csv", SAMPLE_COLUMNS)
    steps = _read_csv(path / "steps.csv", STEP_COLUMNS)
    steps["phase"] = steps["phase"].where(steps["phase"].notna(), "test").replace("", "test")
    events = [ln for ln in _read_complete_lines(path / "events.log").splitlines() if ln]
    if manifest.get("repaired_in_memory"):
        events.append(f"{manifest['recovered_utc']} ERROR {manifest['reason']} (in memory only)")
    return Run(path, manifest, samples, steps, events, recovered, notes)


def recover_runs(parent: str | os.PathLike) -> list[Path]:
    """Mark every dead "running" run directly under `parent` aborted; return those paths."""
    parent = Path(parent)
    fixed = []
    if not parent.is_dir():
        return fixed
    for child in sorted(parent.iterdir()):
        mpath = child / "manifest.json"
        if not mpath.is_file():
            continue
        try:
            manifest = json.loads(mpath.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if mark_aborted_if_dead(child, manifest):
            fixed.append(child)
    return fixed
