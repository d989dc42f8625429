"""`softbend doctor`: is this rig ready for a run? One check per thing that can be wrong.

(About 780 lines, over the usual 600: the two targets and six independent check functions
share the tolerances named at the top; split by check group if it grows further.)

    checks = run_doctor(target, skip=(), say=print) -> list[Check(name, ok, detail, raw)]

A target is the virtual rig (`VirtualTarget`, faults injectable) or a rig file
(`HardwareTarget`: each device opened on its own, so one missing device fails its checks
and not the others). Checks, in order:

- serial ports: every port with its USB id; the usual Nano USB chips are named
- firmware: the controller's ID against this checkout's firmware/src/config.h (how to flash
  when they differ); link priority: whether the link process may run at real-time priority
  here (what to add to limits.d when it may not)
- calibrator: its raw lines, whether the rig file's profile parses them, and a proposed
  profile (rig.devices.calibrator_guess) when it does not; later checks then use it
- force: GSV-8 handshake (data rate, serial number, value frames; raw frames shown), zero,
  and the sign: the tip is pressed (on the virtual rig the twin presses it) and the force
  must rise
- camera: markers found, the angle at rest, a blur score (the markers' edge width) and the
  frame rate
- valve: open loop at 10, 15, 20 and back at 15, 10 kPa against the calibrator (gain and
  offset of the middle of the hysteresis loop against the nominal, the hysteresis against
  the datasheet), and a 3 s hold at 20 kPa (chamber against the valve's own monitor, and
  drift): a leak between valve and actuator shows as a chamber below the monitor
"""

from __future__ import annotations

import math
import re
import statistics
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# USB ids of the chips a Nano (or its clone) uses for its serial port
USB_CHIPS = {
    "0403:6001": "FTDI FT232R (Nano)",
    "1a86:7523": "WCH CH340 (Nano clone)",
    "1a86:55d4": "WCH CH9102 (Nano clone)",
    "2341:0043": "ATmega16U2 (Arduino Uno R3-style USB)",
    "2341:0001": "ATmega8U2 (Arduino Uno-style USB)",
    "10c4:ea60": "Silicon Labs CP210x (Nano clone)",
    "2341:0058": "Arduino Nano Every: an ATmega4809, not the ATmega328P this firmware needs",
}
NANO_CHIPS = {k for k in USB_CHIPS if k != "2341:0058"}

CHECK_GROUPS = ("ports", "firmware", "calibrator", "force", "camera", "valve")

# The valve's open-loop transfer (chamber kPa against the commanded kPa) through the
# firmware's calibration: nominal gain 1, offset 0. The bounds are firmware/README.md's
# calibration bounds ("Calibration bounds"): the command span cs +/- 4 % (supply 2 %, gain
# 1 %, valve linearity 1 %) and the command zero cz 0-4.4 kPa (a valve that needs a little
# command before it lifts, up to its 0.5 % F.S. hysteresis); above 0 a choice: 1 kPa for the
# fit over 10-20 kPa (a valve giving pressure at 0 V is broken).
VALVE_NOMINAL_GAIN = 1.0
VALVE_GAIN_TOL = 0.04
VALVE_OFFSET_MIN_KPA = -4.4
VALVE_OFFSET_MAX_KPA = 1.0
VALVE_SETPOINTS_KPA = (10.0, 15.0, 20.0)  # up, then down again (hysteresis)
VALVE_HYSTERESIS_LIMIT_KPA = 4.5  # ITV2050 datasheet: 0.5 % F.S. or less
HOLD_KPA = 20.0
LEAK_LIMIT_KPA = 1.5  # chamber below the valve's monitor (the monitor is 1.1 kPa per count)
DRIFT_LIMIT_KPA_PER_S = 0.2
FORCE_ZERO_TOL_N = 0.05
PRESS_N = 2.0  # the twin's press; a finger on the tip gives a few N
PRESS_MIN_N = 0.5
REST_ANGLE_LIMIT_DEG = 3.0
MIN_FPS = 2.0  # one frame per settled step is all a quasi-static run needs


@dataclass
class Check:
    name: str
    ok: bool
    detail: str
    raw: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = {"name": self.name, "ok": self.ok, "detail": self.detail}
        if self.raw:
            d["raw"] = list(self.raw)
        return d


def expected_firmware() -> dict:
    """FW_VERSION and PROTO_VERSION of this checkout's firmware/src/config.h."""
    try:
        text = (ROOT / "firmware" / "src" / "config.h").read_text()
    except OSError:
        return {}
    out = {}
    m = re.search(r'#define\s+FW_VERSION\s+"([^"]+)"', text)
    if m:
        out["firmware_version"] = m.group(1)
    m = re.search(r"#define\s+PROTO_VERSION\s+(\d+)", text)
    if m:
        out["protocol_version"] = int(m.group(1))
    return out


def list_ports() -> list[dict]:
    try:
        from serial.tools import list_ports as lp
    except ImportError:
        return []
    out = []
    for p in sorted(lp.comports(), key=lambda p: p.device):
        usb = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else None
        out.append(
            {
                "device": p.device,
                "usb": usb,
                "chip": USB_CHIPS.get(usb or ""),
                "description": p.description or "",
            }
        )
    return out


def _mean(xs):
    return statistics.fmean(xs) if xs else float("nan")


# -- targets ----------------------------------------------------------------------------------
class VirtualTarget:
    """The virtual rig, opened for the doctor (faults injected at once or after S seconds)."""

    kind = "virtual"

    def __init__(self, backend: str = "auto", inject=()):
        self.backend = backend
        self.inject = list(inject)
        self.rig = None
        self.errors: dict[str, str] = {}
        self.config: dict = {}

    def open(self):
        import numpy as np

        from rig.prediction import paper_line
        from rig.virtual import VirtualRig

        # the doctor looks at the rig at rest and at 10-20 kPa: no simulation needed
        pred = paper_line(np.arange(0.0, 30.0 + 1e-9, 5.0), "softbend doctor: the rig at rest")
        self.rig = VirtualRig(backend=self.backend, prediction=pred).open()
        for name, at in self.inject:
            if at > 0:
                self.rig.schedule(name, at)
            else:
                self.rig.inject(name)
        return self

    def device(self, name):
        return getattr(self.rig, name, None)

    def absent(self) -> set:
        return set()

    def firmware(self) -> dict:
        return dict(self.rig.firmware)

    def virtual_ports(self) -> list[str]:
        backend = getattr(self.rig, "backend", None)
        port = getattr(backend, "port", None)
        return [f"{port} (virtual rig: firmware in {backend.kind})"] if port else []

    def press(self, N: float, say) -> None:
        self.rig.press_tip(N)

    def release(self) -> None:
        self.rig.press_tip(0.0)

    def press_timeout_s(self) -> float:
        return 1.5

    def close(self):
        if self.rig is not None:
            self.rig.close()


class HardwareTarget:
    """A rig file's devices, each opened on its own (its error is its checks' detail)."""

    kind = "hardware"

    def __init__(self, config: dict, path: str, press_timeout_s: float = 15.0):
        self.config = config
        self.path = path
        self.errors: dict[str, str] = {}
        self.devices: dict = {}
        self._firmware: dict = {}
        self._press_timeout_s = press_timeout_s

    def _try(self, name, fn):
        try:
            self.devices[name] = fn()
        except Exception as exc:  # each device's own one-line reason
            self.errors[name] = " ".join(str(exc).split()) or type(exc).__name__

    def open(self):
        from rig.devices.rig_config import calibrator_profile, open_gsv8
        from rig.rigfile import get

        c = self.config

        def valve():
            from rig.devices.valve import Valve
            from rig.link.link import ValveLink

            link = ValveLink(c["valve"]["port"], baud=get(c, "valve", "baud"))
            self._firmware = dict(link.identify or {})
            return Valve(link)

        self._try("valve", valve)
        if "calibrator" in c:
            from rig.devices.calibrator import PressureCalibrator

            self._try(
                "calibrator",
                lambda: PressureCalibrator.open(
                    get(c, "calibrator", "port"), calibrator_profile(c, self.path)
                ),
            )
        if "force" in c and get(c, "force", "type") == "gsv8":

            def force():
                sensor = open_gsv8(c)
                sensor.start(rate_hz=get(c, "force", "rate_hz"), zero=False)
                return sensor

            self._try("force", force)
        if "camera" in c:
            from rig.devices.camera_config import open_camera

            where = f"{self.path} [camera]"
            self._try("camera", lambda: open_camera(c["camera"], Path(self.path).parent, where)[0])
        return self

    def device(self, name):
        return self.devices.get(name)

    def absent(self) -> set:
        """Check groups for devices this rig file does not have (skipped, not failed)."""
        from rig.rigfile import get

        out = {g for g in ("calibrator", "camera") if g not in self.config}
        if "force" not in self.config or get(self.config, "force", "type") != "gsv8":
            out.add("force")
        return out

    def firmware(self) -> dict:
        if "valve" in self.errors:
            raise RuntimeError(self.errors["valve"])
        return self._firmware

    def virtual_ports(self) -> list[str]:
        return []

    def press(self, N: float, say) -> None:
        say(
            f"force: press the actuator's tip (or the load cell) by hand now, "
            f"within {self._press_timeout_s:g} s"
        )

    def release(self) -> None:
        pass

    def press_timeout_s(self) -> float:
        return self._press_timeout_s

    def close(self):
        for dev in self.devices.values():
            try:
                dev.close()
            except Exception:
                pass


# -- checks -----------------------------------------------------------------------------------
def check_ports(t) -> list[Check]:
    ports = list_ports()
    raw = [
        f"{p['device']}  {p['usb'] or '-'}  {p['chip'] or p['description']}".rstrip() for p in ports
    ]
    raw += t.virtual_ports()
    nanos = [p["device"] for p in ports if p["usb"] in NANO_CHIPS]
    n_usb = sum(1 for p in ports if p["usb"])
    found = f"{len(ports)} serial ports ({n_usb} USB)" + (
        f"; a Nano's USB chip on {', '.join(nanos)}" if nanos else ""
    )
    if t.kind == "virtual":
        return [Check("serial ports", True, f"{found}; the virtual rig uses its own pty", raw)]
    from rig.rigfile import get

    wanted = [("valve", get(t.config, "valve", "port"))]
    for section in ("calibrator", "force"):
        if section in t.config and not (
            section == "force" and get(t.config, "force", "type") != "gsv8"
        ):
            wanted.append((section, get(t.config, section, "port")))
    missing = [f"[{s}] {p}" for s, p in wanted if not Path(p).exists() and "://" not in p]
    if missing:
        return [
            Check(
                "serial ports",
                False,
                f"{found}; not there: {', '.join(missing)} (plug it in, or fix the rig file)",
                raw,
            )
        ]
    return [Check("serial ports", True, f"{found}; every port in the rig file exists", raw)]


def check_firmware(t) -> list[Check]:
    want = expected_firmware()
    port = t.config.get("valve", {}).get("port", "PORT")
    flash = f"flash it: softbend firmware flash --port {port}"
    try:
        ident = t.firmware()
    except Exception as exc:
        return [Check("firmware", False, f"{' '.join(str(exc).split())}; {flash}")]
    fw, proto = ident.get("firmware_version"), ident.get("protocol_version")
    if fw == "sim":
        return [Check("firmware", True, "no firmware: the virtual rig's twin valve")]
    text = f"{ident.get('device', '?')} fw {fw} protocol {proto} build {ident.get('build_id')}"
    if want and (fw != want.get("firmware_version") or proto != want.get("protocol_version")):
        return [
            Check(
                "firmware",
                False,
                f"{text}; this checkout builds fw {want.get('firmware_version')} protocol "
                f"{want.get('protocol_version')}: {flash}",
            )
        ]
    return [Check("firmware", True, f"{text} (matches firmware/src/config.h)")]


def check_link_priority() -> list[Check]:
    """Whether the link process (rig.link.process) may run at real-time priority here: a
    throwaway child asks for it the way the link process does."""
    import getpass
    import subprocess
    import sys

    code = "from rig.link.priority import ask_for_priority; print(ask_for_priority())"
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    got = done.stdout.strip() or f"unknown ({' '.join(done.stderr.split())[-200:]})"
    if got.startswith("SCHED_RR"):
        return [
            Check(
                "link priority",
                True,
                f"the link process runs at {got}: a busy PC cannot starve its heartbeat",
            )  # fmt: skip
        ]
    fix = (
        f"allow real-time priority: a line '{getpass.getuser()} - rtprio 1' in "
        "/etc/security/limits.d/softbend.conf, then log in again"
    )
    return [
        Check(
            "link priority",
            False,
            f"the link process runs at {got}: on a busy PC its heartbeat can be held up past "
            f"the firmware's 0.5 s watchdog and runs then vent; {fix}",
        )
    ]


def check_calibrator(t, say) -> list[Check]:
    from rig.devices.calibrator_guess import propose_profile

    cal = t.device("calibrator")
    if cal is None:
        why = t.errors.get("calibrator", "no [calibrator] in the rig file")
        return [Check("calibrator", False, why)]
    cal.raw_lines.clear()  # fresh lines only
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and len(cal.raw_lines) < 20:
        time.sleep(0.05)
    lines = list(cal.raw_lines)[-20:]
    raw = [repr(ln) for ln in lines[:8]]
    if not lines:
        return [
            Check(
                "calibrator",
                False,
                f"no lines in 3 s on {cal.port_name} (baud {cal.profile.baud}? does it need "
                "a poll command?)",
            )
        ]
    parsed = [cal.profile.parse(ln) for ln in lines if ln.endswith(b"\n")]
    good = [v for v in parsed if v is not None]
    if len(good) >= 0.8 * len(lines):
        return [
            Check(
                "calibrator",
                True,
                f"profile {cal.profile.name!r} parses {len(good)} of {len(lines)} lines "
                f"(now {_mean(good):.3f} kPa)",
                raw,
            )
        ]
    prop = propose_profile(lines)
    head = (
        f"profile {cal.profile.name!r} parses {len(good)} of {len(lines)} lines "
        f"(first {lines[0][:40]!r})"
    )
    if prop is None:
        return [Check("calibrator", False, f"{head}; no profile found: write a regex", raw)]
    cal.profile = prop.profile  # the valve checks read the calibrator through it
    note = f" ({prop.note})" if prop.note else ""
    toml = prop.toml().replace("\n", "; ")
    return [
        Check(
            "calibrator",
            False,
            f"{head}; proposed (parses {prop.parsed} of {prop.total}, "
            f"{prop.values_kPa[-1]:.3f} kPa): {toml}{note}",
            raw + ["proposed profile for the rig file:"] + prop.toml().splitlines(),
        )
    ]


def _force_window(sensor, seconds: float) -> list[float]:
    out, last = [], None
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        v = sensor.latest()
        if v is not None and v is not last:
            out.append(v[1])
            last = v
        time.sleep(0.01)
    return out


def check_force(t, say) -> list[Check]:
    from rig.devices.gsv8 import hexbytes

    sensor = t.device("force")
    if sensor is None:
        why = t.errors.get("force", "no GSV-8 in the rig file ([force] type = gsv8)")
        return [Check("force: handshake", False, why)]
    checks = []
    try:
        rate = sensor.read_data_rate()
        try:
            serial_no = f"serial {sensor.serial_number()}"
        except Exception as exc:
            serial_no = f"serial number refused ({exc})"
        frames0, t0 = sensor.value_frames, time.monotonic()
        time.sleep(0.3)
        while sensor.value_frames == frames0 and time.monotonic() - t0 < 2.0:
            time.sleep(0.05)  # a loaded host: give the stream up to 2 s to show a frame
        window = time.monotonic() - t0
        streaming = sensor.value_frames - frames0
        ok = streaming > 0
        all_ch = sensor.latest_all() or []
        detail = (
            f"GSV-8 answers: data rate {rate:g} Hz, {serial_no}, {streaming} value frames in "
            f"{window:.1f} s of {len(all_ch)} channels; force = channel {sensor.channel}"
            + ("" if ok else "; no value frames: is the stream started?")
        )
    except Exception as exc:
        ok, detail = False, f"{' '.join(str(exc).split())}"
    raw = [f"{d} {hexbytes(f)}" for d, f in list(sensor.raw_log)]
    checks.append(Check("force: handshake", ok, detail, raw))
    if not ok:
        return checks
    try:
        sensor.set_zero(0)
        time.sleep(0.2)
        zero = _force_window(sensor, 0.5)
        z = _mean(zero)
        ok = abs(z) <= FORCE_ZERO_TOL_N
        checks.append(
            Check(
                "force: zero",
                ok,
                f"after set zero (all channels) {z:+.3f} N at rest"
                + ("" if ok else f", more than {FORCE_ZERO_TOL_N} N: is something touching it?"),
            )
        )
    except Exception as exc:
        checks.append(Check("force: zero", False, " ".join(str(exc).split())))
        return checks
    before_all = list(sensor.latest_all() or [])
    t.press(PRESS_N, say)
    deadline = time.monotonic() + t.press_timeout_s()
    delta, moved = 0.0, []
    try:
        while time.monotonic() < deadline:
            time.sleep(0.05)
            v = sensor.latest()
            delta = (v[1] if v else z) - z
            if abs(delta) >= PRESS_MIN_N:
                time.sleep(0.2)
                v = sensor.latest()
                delta = v[1] - z
                after_all = list(sensor.latest_all() or [])
                moved = [a - b for a, b in zip(after_all, before_all, strict=False)]
                break
    finally:
        t.release()
    sign = sensor.sign
    if delta >= PRESS_MIN_N:
        checks.append(
            Check("force: sign", True, f"pressing the tip: the force rose by {delta:.2f} N")
        )
    elif delta <= -PRESS_MIN_N:
        checks.append(
            Check(
                "force: sign",
                False,
                f"pressing the tip: the force fell by {-delta:.2f} N: the sign is swapped; "
                f"set [force] sign = {-sign:g} in the rig file (now {sign:g})",
            )
        )
    else:
        hint = ""
        if moved:
            k = max(range(len(moved)), key=lambda i: abs(moved[i]))
            if abs(moved[k]) >= PRESS_MIN_N:
                hint = f"; channel {k + 1} moved {moved[k]:+.2f} N: set [force] channel = {k + 1}"
        checks.append(
            Check(
                "force: sign",
                False,
                f"pressing the tip: the force changed by {delta:+.2f} N only (press harder, or "
                f"wrong channel {sensor.channel}){hint}",
            )
        )
    return checks


def _angle_config(t):
    """The live angle's AngleConfig: the rig file's [camera] (camera file, marker, zero)."""
    if "camera" not in t.config:
        from vision import AngleConfig

        return AngleConfig()
    from rig.devices.camera_config import angle_config

    return angle_config(t.config["camera"], Path(t.path).parent, f"{t.path} [camera]")


def check_camera(t, say) -> list[Check]:
    cam = t.device("camera")
    names = ("camera: markers", "camera: angle at rest", "camera: sharpness", "camera: frame rate")
    if cam is None:
        why = t.errors.get("camera", "no [camera] in the rig file")
        return [Check(names[0], False, why)]
    try:
        from vision import measure_angle
    except ImportError:
        return [Check(names[0], False, "vision is not installed: angles cannot be measured")]
    import cv2

    try:
        cfg = _angle_config(t)
        frames, t0 = [], time.monotonic()
        for _ in range(8):
            frames.append(cam.grab())
        fps = (len(frames) - 1) / max(1e-6, frames[-1].t - frames[0].t)
        grab_s = time.monotonic() - t0
    except Exception as exc:
        return [Check(names[0], False, f"no frames: {' '.join(str(exc).split())}")]
    results = [measure_angle(f.image, cfg) for f in frames]
    good = [r for r in results if r.ok]
    h, w = frames[0].image.shape[:2]
    checks = []
    if len(good) >= len(results) // 2 + 1:
        checks.append(
            Check(names[0], True, f"both markers in {len(good)} of {len(results)} frames ({w}x{h})")
        )
    else:
        errors = sorted({r.error for r in results if r.error})
        checks.append(
            Check(
                names[0],
                False,
                f"markers found in {len(good)} of {len(results)} frames "
                f"({'; '.join(errors)[:120]}): is the marker sheet in view and lit? "
                "(print it: softbend markers)",
            )
        )
    if good:
        rest = _mean([r.angle_deg for r in good])
        ok = rest <= REST_ANGLE_LIMIT_DEG
        checks.append(
            Check(
                names[1],
                ok,
                f"{rest:.2f} deg at 0 kPa"
                + ("" if ok else f" (over {REST_ANGLE_LIMIT_DEG:g}: set [camera] zero_frame)"),
            )
        )
        widths = [
            m.edge_width_px
            for r in good
            for m in (r.base, r.tip)
            if getattr(m, "edge_width_px", None)
        ]
        wmax = max(widths) if widths else float("nan")
        limit = 0.8 * cfg.max_edge_width_px
        ok = wmax <= limit
        checks.append(
            Check(
                names[2],
                ok,
                f"marker edge width {wmax:.2f} px (blur score; vision refuses over "
                f"{cfg.max_edge_width_px:g} px)" + ("" if ok else ": focus the lens, more light"),
            )
        )
    else:
        grey = (
            cv2.cvtColor(frames[0].image, cv2.COLOR_BGR2GRAY)
            if frames[0].image.ndim == 3
            else frames[0].image
        )
        lap = float(cv2.Laplacian(grey, cv2.CV_64F).var())
        checks.append(Check(names[1], False, "not measured: no markers"))
        checks.append(
            Check(names[2], False, f"not measured: no markers (Laplacian variance {lap:.0f})")
        )
    ok = fps >= MIN_FPS
    checks.append(
        Check(
            names[3],
            ok,
            f"{fps:.1f} frames/s over {len(frames)} frames ({grab_s:.1f} s)"
            + ("" if ok else f": below {MIN_FPS:g}"),
        )
    )
    return checks


def _settle(cal, max_s: float = 4.0) -> float:
    """Wait for the calibrator to settle (two 0.4 s means within 0.1 kPa); its last mean."""
    deadline = time.monotonic() + max_s
    time.sleep(0.4)
    last = _mean(cal.window(0.4))
    while time.monotonic() < deadline:
        time.sleep(0.4)
        now = _mean(cal.window(0.4))
        if abs(now - last) < 0.1:
            return now
        last = now
    return last


def check_valve(t, say) -> list[Check]:
    valve, cal = t.device("valve"), t.device("calibrator")
    names = ("valve: open loop", "valve: leak (hold)")
    if valve is None or cal is None:
        why = (
            t.errors.get("valve") or t.errors.get("calibrator") or "needs the valve and calibrator"
        )
        return [Check(names[0], False, why)]
    deadline = time.monotonic() + 1.5  # a profile proposed just now needs a line or two
    while (cal.latest() is None or cal.age_s() > 1.0) and time.monotonic() < deadline:
        time.sleep(0.05)
    if cal.latest() is None or cal.age_s() > 1.0:
        return [
            Check(names[0], False, "the calibrator gives no readings (see the calibrator check)")
        ]
    up = list(VALVE_SETPOINTS_KPA)
    down = up[-2::-1]
    say(f"valve: open loop at {', '.join(f'{p:g}' for p in up + down)} kPa, a hold at {up[-1]:g}")
    rows = []

    def point(sp, direction):
        valve.set_pressure_kPa(sp)
        chamber = _settle(cal)
        st = valve.latest()
        if st is not None and st.state == "FAULT":
            raise RuntimeError(
                f"the controller went to FAULT ({', '.join(st.faults) or '?'}) at {sp:g} kPa "
                "and vented; the valve checks stop there (host-watchdog: the host was silent "
                "for 500 ms, e.g. an overloaded machine)"
            )
        rows.append((sp, chamber, st.monitor_kPa if st else float("nan"), direction))

    try:
        valve.arm()
        for sp in up:
            point(sp, "up")
        # the hold: the top setpoint, 3 s
        t0 = time.monotonic()
        held = []
        while time.monotonic() - t0 < 3.0:
            time.sleep(0.1)
            r = cal.latest()
            st = valve.latest()
            held.append((time.monotonic() - t0, r.pressure_kPa, st.monitor_kPa if st else math.nan))
        for sp in down:
            point(sp, "down")
    except Exception as exc:
        st = valve.latest()
        if st is not None and st.state == "FAULT" and "FAULT" not in str(exc):
            exc = RuntimeError(  # a refused SET because the controller had faulted: say that
                f"the controller went to FAULT ({', '.join(st.faults) or '?'}) and vented "
                f"({' '.join(str(exc).split())}); host-watchdog: the host was silent for "
                "500 ms, e.g. an overloaded machine"
            )
        return [Check(names[0], False, " ".join(str(exc).split()))]
    finally:
        for step in (valve.vent, valve.disarm):
            try:
                step()
            except Exception:
                pass
    xs = [r[0] for r in rows]
    ys = [r[1] for r in rows]
    raw = [
        f"command {sp:5.1f} kPa {d:>4}  chamber {c:6.2f} kPa  monitor {m:6.2f} kPa"
        for sp, c, m, d in rows
    ]
    # hysteresis: down minus up at the setpoints met both ways (the fit averages it out)
    ups = {r[0]: r[1] for r in rows if r[3] == "up"}
    hyst = _mean([r[1] - ups[r[0]] for r in rows if r[3] == "down" and r[0] in ups])
    if max(ys) - min(ys) < 0.2 * (max(xs) - min(xs)):
        checks = [
            Check(
                names[0],
                False,
                f"the chamber stayed at {_mean(ys):.1f} kPa for {min(xs):g}-{max(xs):g} kPa "
                "commands: the valve does not follow (stuck, no supply air, or not wired)",
                raw,
            )
        ]
    else:
        # the middle of the hysteresis loop: the up and the down line, averaged
        fits = [
            statistics.linear_regression(
                [r[0] for r in rows if r[3] == d], [r[1] for r in rows if r[3] == d]
            )
            for d in ("up", "down")
        ]
        gain = _mean([f.slope for f in fits])
        offset = _mean([f.intercept for f in fits])
        ok = (
            abs(gain - VALVE_NOMINAL_GAIN) <= VALVE_GAIN_TOL
            and VALVE_OFFSET_MIN_KPA <= offset <= VALVE_OFFSET_MAX_KPA
            and not abs(hyst) > VALVE_HYSTERESIS_LIMIT_KPA
        )
        checks = [
            Check(
                names[0],
                ok,
                f"chamber = {gain:.3f} x command {offset:+.2f} kPa (nominal {VALVE_NOMINAL_GAIN:g} "
                f"+/- {VALVE_GAIN_TOL:g}, offset {VALVE_OFFSET_MIN_KPA:+g} to "
                f"{VALVE_OFFSET_MAX_KPA:+g} kPa), hysteresis {hyst:+.2f} kPa (at most "
                f"{VALVE_HYSTERESIS_LIMIT_KPA:g})"
                + (
                    ""
                    if ok
                    else ": calibrate it (softbend ramp --valve-calibration), check for leaks"
                ),
                raw,
            )
        ]
    chamber = [h[1] for h in held]
    monitor = [h[2] for h in held if not math.isnan(h[2])]
    below = _mean(monitor) - _mean(chamber)
    drift = (
        statistics.linear_regression([h[0] for h in held], chamber).slope if len(held) > 2 else 0.0
    )
    reached = abs(_mean(chamber) - HOLD_KPA) <= 0.25 * HOLD_KPA
    ok = reached and below <= LEAK_LIMIT_KPA and abs(drift) <= DRIFT_LIMIT_KPA_PER_S
    detail = (
        f"at {HOLD_KPA:g} kPa for 3 s: chamber {_mean(chamber):.2f} kPa, the "
        f"valve's monitor {_mean(monitor):.2f} kPa, drift {drift:+.3f} kPa/s"
    )
    if not reached:
        detail += f": the chamber never reached {HOLD_KPA:g} kPa, nothing to hold (see open loop)"
    elif below > LEAK_LIMIT_KPA:
        detail += (
            f": a leak between valve and actuator (over {LEAK_LIMIT_KPA:g} kPa below the "
            "monitor); check the fittings and the actuator"
        )
    elif abs(drift) > DRIFT_LIMIT_KPA_PER_S:
        detail += f": the pressure drifts (over {DRIFT_LIMIT_KPA_PER_S:g} kPa/s)"
    checks.append(Check(names[1], ok, detail))
    return checks


def run_doctor(target, skip=(), say=lambda text: None) -> list[Check]:
    checks: list[Check] = []
    steps = [
        ("ports", lambda: check_ports(target)),
        ("firmware", lambda: check_firmware(target) + check_link_priority()),
        ("calibrator", lambda: check_calibrator(target, say)),
        ("force", lambda: check_force(target, say)),
        ("camera", lambda: check_camera(target, say)),
        ("valve", lambda: check_valve(target, say)),
    ]
    absent = target.absent()
    for group, fn in steps:
        if group in skip:
            continue
        if group in absent:
            say(f"--   {group}: not in the rig file, not checked")
            continue
        try:
            got = fn()
        except Exception as exc:  # a check's own bug or an unforeseen device state: one line
            got = [Check(group, False, f"{type(exc).__name__}: {' '.join(str(exc).split())}")]
        for c in got:
            say(("ok   " if c.ok else "FAIL ") + f"{c.name}: {c.detail}")
            for line in c.raw:
                say(f"       {line}")
        checks += got
    return checks
