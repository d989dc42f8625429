"""softbend vision: the bending angle from camera frames. Knows nothing of the rig.

Public API: AngleConfig, AngleResult, AngleTracker, CameraCalibration, measure_angle (loaded
on first use, PEP 562: importing a vision submodule does not load OpenCV's whole stack).
"""

from __future__ import annotations

import importlib

_WHERE = {
    name: "vision.measure"
    for name in ("AngleConfig", "AngleResult", "AngleTracker", "CameraCalibration", "measure_angle")
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vision' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
