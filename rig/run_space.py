"""The space a run folder needs and what a full disk looks like (rig.runs uses it).

check_space(parent, plan, ...) refuses a plan that cannot fit before the folder is made
(NotEnoughSpace, a RunFailed: one line); DiskFull is the OSError a write raises when the disk
is full mid-run, naming the file system; estimate_run_bytes, free_bytes, mount_of, human_bytes.
"""

from __future__ import annotations

import errno
import math
import os
from pathlib import Path

from rig.errors import RunFailed


class DiskFull(OSError):
    """No space left for a run folder's file: one line naming the file system and the file."""

    def __init__(
        self,
        message: str,
        *,
        folder: str | None = None,
        file: str | None = None,
        free_bytes: int | None = None,
    ):
        super().__init__(errno.ENOSPC, message)
        self.message = message
        self.folder = folder
        self.file = file
        self.free_bytes = free_bytes

    def __str__(self) -> str:
        return self.message


class NotEnoughSpace(RunFailed):
    """The run cannot fit in the free space of its folder: refused before anything is armed."""


DISK_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
SAMPLE_ROW_BYTES = 80  # a samples.csv row is ~50 bytes (measured); 80 leaves room for faults
STEP_ROW_BYTES = 256  # a steps.csv row is ~140 bytes with a frame name
EVENT_BYTES_PER_STEP = 400  # events.log: a few lines a step at most, warnings included
DEFAULT_FRAME_SIZE = (1280, 720)  # the virtual rig's frames; a camera of unknown size
SPACE_MARGIN = 1.25  # on top of the estimate: file-system blocks, metadata, a longer run
RESERVE_NAME = ".disk-reserve"  # pre-allocated at the start, freed for the final manifest
RESERVE_MIN_BYTES = 16 * 1024


def _is_full(exc: BaseException) -> bool:
    return isinstance(exc, OSError) and exc.errno in DISK_ERRNOS


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    done = 0
    while done < len(view):
        done += os.write(fd, view[done:])


def free_bytes(path: str | os.PathLike) -> int | None:
    """Bytes an unprivileged writer may still use on the file system of `path`."""
    try:
        st = os.statvfs(path)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def mount_of(path: str | os.PathLike) -> tuple[str, str, str]:
    """(mount point, file-system type, source) of the file system holding `path`."""
    real = os.path.realpath(path)
    best = ("/", "", "")
    try:
        with open("/proc/self/mountinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                parts = line.split()
                if " - " not in line or len(parts) < 5:
                    continue
                mnt = parts[4].replace("\\040", " ")
                after = line.split(" - ", 1)[1].split()
                inside = real == mnt or real.startswith(mnt.rstrip("/") + "/")
                if inside and len(mnt) >= len(best[0]):
                    best = (mnt, after[0] if after else "", after[1] if len(after) > 1 else "")
    except OSError:
        return (real, "", "")
    return best


def human_bytes(n: float | None) -> str:
    if n is None:
        return "unknown"
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return f"{int(n)} bytes"


def disk_full_error(folder: str | os.PathLike, what: str) -> DiskFull:
    """The DiskFull of `what` (a file name) in `folder`: names the mount and what is free."""
    folder = str(folder)
    mnt, fstype, source = mount_of(folder)
    free = free_bytes(folder)
    dev = ", ".join(x for x in (fstype, source if source not in ("", fstype) else "") if x)
    free_text = f"{free} bytes free" if free is not None else "free space unknown"
    return DiskFull(
        f"disk full: no space left on {mnt} ({dev + ', ' if dev else ''}{free_text}) "
        f"while writing {what}",
        folder=folder,
        file=what,
        free_bytes=free,
    )


def frame_bytes_of(rig: dict | None) -> int:
    """A bound on one frame's PNG: the raw size of the camera's image (PNG of a camera
    image is smaller: 40 % of raw for the virtual rig's noisy frames, measured)."""
    cam = ((rig or {}).get("devices") or {}).get("camera") or {}
    try:
        w, h = int(cam.get("width") or 0), int(cam.get("height") or 0)
    except (TypeError, ValueError):
        w = h = 0
    if w <= 0 or h <= 0:
        w, h = DEFAULT_FRAME_SIZE
    return w * h * 3


def estimate_run_bytes(
    plan, *, frame_bytes: int | None = None, rig: dict | None = None, manifest_bytes: int = 8192
) -> dict:
    """What a run of `plan` (a rig.plans.Plan, or anything with its estimate(), sample_hz
    and frames; rig.runs takes its to_dict() too) writes, in bytes: samples (sample_hz x
    the plan's worst-case duration x SAMPLE_ROW_BYTES), steps, frames (one per step when
    frames are on; frame_bytes, else the raw size of the rig's camera image), and the fixed
    part (manifest twice while it is replaced, events, the reserve), with SPACE_MARGIN."""
    p = plan if hasattr(plan, "estimate") else None
    samples = steps = frames = events = 0
    if p is not None:
        try:
            est = p.estimate()
            n_steps = int(est["steps"])
            duration = float(est["worst_case_s"])
        except Exception:
            n_steps, duration = 0, 0.0
        samples = int(math.ceil(p.sample_hz * duration * SAMPLE_ROW_BYTES))
        steps = n_steps * STEP_ROW_BYTES
        events = n_steps * EVENT_BYTES_PER_STEP
        if p.frames:
            frames = n_steps * int(frame_bytes or frame_bytes_of(rig))
    reserve = reserve_bytes(manifest_bytes)
    fixed = 2 * manifest_bytes + events + 6 * 4096 + reserve  # six files and folders
    total = int((samples + steps + frames + fixed) * SPACE_MARGIN)
    return {
        "samples": samples,
        "steps": steps,
        "frames": frames,
        "fixed": fixed,
        "reserve": reserve,
        "total": total,
    }


def reserve_bytes(manifest_bytes: int) -> int:
    """Room kept for the final manifest and the last events: twice the starting manifest
    (the end adds the summary and final state) plus 4 KiB, at least RESERVE_MIN_BYTES."""
    n = max(RESERVE_MIN_BYTES, 2 * manifest_bytes + 4096)
    return (n + 4095) // 4096 * 4096


def check_space(
    parent: str | os.PathLike,
    plan,
    *,
    frame_bytes: int | None = None,
    rig: dict | None = None,
    manifest_bytes: int = 8192,
) -> dict:
    """Raise NotEnoughSpace (a RunFailed: exit 1, one line) when a run of `plan` cannot fit
    in the free space of `parent`; else the estimate (estimate_run_bytes) and what is free."""
    est = estimate_run_bytes(plan, frame_bytes=frame_bytes, rig=rig, manifest_bytes=manifest_bytes)
    free = free_bytes(parent)
    est["free"] = free
    if free is not None and est["total"] > free:
        parts = [f"{human_bytes(est[k])} {k}" for k in ("samples", "steps", "frames") if est[k]]
        raise NotEnoughSpace(
            f"not enough space in {parent}: the run needs about {human_bytes(est['total'])} "
            f"({', '.join(parts + [human_bytes(est['fixed']) + ' manifest, events and reserve'])}"
            f", with a {SPACE_MARGIN:g}x margin), {human_bytes(free)} free"
        )
    return est


def _check_writable(parent: Path) -> None:
    """RunFailed in one line when `parent` is on a read-only mount or not ours to write."""
    try:
        read_only = bool(os.statvfs(parent).f_flag & os.ST_RDONLY)
    except OSError:
        read_only = False
    if read_only:
        raise RunFailed(f"cannot make a run folder in {parent}: Read-only file system")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunFailed(f"cannot make a run folder in {parent}: Permission denied")
