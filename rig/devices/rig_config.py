"""A real rig from a rig file (TOML), or the virtual rig ("virtual", the default).

Every key, its type, default and range is in `rig.rigfile.KEYS` (`softbend rig init`
writes them all, commented); `load_rig_config` validates a file against that table.
"""

from __future__ import annotations

from pathlib import Path

from rig.errors import BadInput


class HardwareRig:
    def __init__(self, config: dict, path: str | None = None):
        self.config = config
        self.path = path
        self.valve = self.calibrator = self.force = self.camera = None
        self.angle_fn = None
        self.camera_setup: dict = {}
        self.firmware: dict = {}
        self.calibration: dict = {}
        self.link = None

    def open(self) -> HardwareRig:

        try:
            self._open()
        except BaseException:
            self.close()
            raise
        return self

    def _open(self) -> None:
        from rig.devices.valve import valve_over_link
        from rig.link.process import LinkProcess
        from rig.rigfile import get

        c = self.config
        if "port" not in c.get("valve", {}):
            raise BadInput(f"rig config {self.path}: [valve] port is required")
        # the link in a process of its own: nothing the host does can starve its heartbeat
        self.link = LinkProcess(c["valve"]["port"], baud=get(c, "valve", "baud"))
        self.valve, self.firmware, self.calibration = valve_over_link(self.link)
        if "calibrator" in c:
            from rig.devices.calibrator import PressureCalibrator

            profile = calibrator_profile(c, self.path)
            port = get(c, "calibrator", "port")
            self.calibrator = PressureCalibrator.open(port, profile)
            wait_for_first_reading(self.calibrator, port)
        kind = get(c, "force", "type") if "force" in c else "none"
        if kind == "gsv8":
            self.force = open_gsv8(c)
            self.force.start(rate_hz=get(c, "force", "rate_hz"))
        elif kind == "analog":
            from rig.devices.analog_force import AnalogForce

            self.force = AnalogForce(
                self.valve,
                N_per_count=get(c, "force", "N_per_count"),
                zero_counts=get(c, "force", "zero_counts"),
                sign=get(c, "force", "sign"),
            )
        if "camera" in c:
            from rig.devices.camera_config import open_camera

            base = Path(self.path).parent if self.path else None
            where = f"rig config {self.path} [camera]"
            # the live angle uses the camera file, marker size and zero frame of the section
            self.camera, self.angle_fn, self.camera_setup = open_camera(c["camera"], base, where)

    def manifest_extra(self) -> dict:
        return {"virtual": False}

    def describe(self) -> dict:
        d = {"type": "hardware", "config": str(self.path), "devices": {}}
        for name in ("valve", "calibrator", "force", "camera"):
            dev = getattr(self, name)
            if dev is not None:
                d["devices"][name] = dev.describe()
        if self.camera_setup:
            d["devices"]["camera"] = {**d["devices"].get("camera", {}), **self.camera_setup}
        return d

    def close(self) -> None:
        from rig.devices.serialport import close_quietly

        close_quietly(self.valve, self.force, self.calibrator, self.camera)

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()
        return False


def wait_for_first_reading(cal, port: str, timeout_s: float = 3.0) -> None:
    """A calibrator must give a valid reading soon after it opens: else say why, in a line."""
    import time

    from rig.devices import DeviceError

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cal.latest() is not None:
            return
        time.sleep(0.05)
    if cal.stats.lines_bad:
        bad = cal.stats.last_bad[-1] if cal.stats.last_bad else b""
        raise DeviceError(
            f"the calibrator on {port} answers wrongly: {cal.stats.lines_bad} lines, none "
            f"matches profile {cal.profile.name!r} (last {bad[:40]!r})"
        )
    raise DeviceError(
        f"the calibrator on {port} sent nothing in {timeout_s:g} s (baud rate? poll command?)"
    )


def calibrator_profile(config: dict, path=None):
    """The calibrator profile of a rig file: the named base profile and the file's keys
    (an empty regex or poll command means the base profile's own)."""
    from rig.devices.calibrator import CalibratorProfile

    cc = {k: v for k, v in config.get("calibrator", {}).items() if k != "port"}
    for key in ("regex", "poll_command"):
        if cc.get(key) == "":
            del cc[key]
    cc.setdefault("profile", "generic-ascii")
    try:
        return CalibratorProfile.from_dict(cc)
    except ValueError as exc:
        raise BadInput(f"rig config {path}: {exc}") from None


def open_gsv8(config: dict):
    from rig.devices.gsv8 import GSV8ForceSensor
    from rig.rigfile import get

    return GSV8ForceSensor.open(
        get(config, "force", "port"),
        get(config, "force", "baud"),
        channel=get(config, "force", "channel"),
        sign=get(config, "force", "sign"),
        full_scale_N=get(config, "force", "full_scale_N"),
    )


def load_rig_config(path: str) -> dict:
    """The validated rig file (rig.rigfile); BadInput in one line when it is not usable."""
    from rig.rigfile import load_rig_file

    return load_rig_file(path)


def make_rig(spec: str | None, kind: str, backend: str = "auto", **virtual_kw):
    """The rig a command runs on: "virtual" (default) or a TOML config path (not opened)."""
    if not spec or spec == "virtual":
        from rig.virtual import VirtualRig

        return VirtualRig(backend=backend, blocked=(kind == "block"), **virtual_kw)
    return HardwareRig(load_rig_config(spec), spec)
