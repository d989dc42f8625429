"""What ends a run: the runner's safety checks, one sample at a time.

    check_sample(rig, plan, st, calibrator_kPa, monitor_kPa, force_N)   # raises Abort
    wait_for_devices(rig)                                               # before arming

The checks: the valve link lost or silent for plan.silent_s; a firmware FAULT; the
calibrator in error or without a valid reading for plan.stale_s; the host limit
(plan.limit_kPa + OVERPRESSURE_MARGIN_KPA on the calibrator, MONITOR_EXTRA_MARGIN_KPA more
on the valve monitor, which is less exact); the force sensor in error, silent for
plan.silent_s or above plan.force_limit_N. The runner vents on every Abort.

A device's silence is judged on the time the host ran (`host_age`): a host that was itself
stopped (SIGSTOP, the machine's load) does not blame the device for what it did not read.

After the vent the chamber is watched, not assumed empty (`VentWatch`): confirmed when the
calibrator (the valve monitor where there is none) reads below VENT_CONFIRM_KPA
(VENT_CONFIRM_MONITOR_KPA on the monitor, which is less exact) within VENT_CONFIRM_S.

Every message that formats a measured value goes through `num()`: a value that is missing,
NaN or infinite is said in words, never printed as "nan".
"""

from __future__ import annotations

import math
import time

OVERPRESSURE_MARGIN_KPA = 2.0  # a reading this far above the host limit ends the run
MONITOR_EXTRA_MARGIN_KPA = 3.0  # the valve monitor's own error: it gets this much more


VENT_CONFIRM_KPA = 1.0  # the calibrator below this after a vent: the chamber is empty
VENT_CONFIRM_MONITOR_KPA = 3.0  # the same on the valve monitor (its own offset near 0)
VENT_CONFIRM_S = 3.0  # ... within this long after the vent request


class Abort(Exception):
    """End the run vented; the message is the manifest's reason."""


def num(v, spec: str = ".2f", missing: str = "not measured") -> str:
    """A measured value for a message: `missing` for None or NaN, "unbounded" for inf."""
    if v is None:
        return missing
    try:
        f = float(v)
    except (TypeError, ValueError):
        return missing
    if math.isnan(f):
        return missing
    if math.isinf(f):
        return "unbounded" if f > 0 else "-unbounded"
    return format(f, spec)


def _silence(age: float) -> str:
    return "ever" if math.isinf(age) else f"{num(age, '.1f')} s"


def classify_exception(exc: BaseException) -> str:
    """The manifest's reason for an exception that ended a run: what it was, not "lost"
    for every link error (a refusal, a timeout and a lost port are different things)."""
    from rig.devices import DeviceError
    from rig.link.link import LinkError
    from rig.run_space import DiskFull

    if isinstance(exc, DiskFull):
        return str(exc)  # "disk full: no space left on MOUNT (...) while writing FILE"
    if isinstance(exc, LinkError):
        text = str(exc)
        if getattr(exc, "reply", None) is not None:  # the firmware answered ERR
            return f"valve controller refused a request: {text}"
        if "connection lost" in text or "link is closed" in text:
            return f"valve link lost: {text}"
        if "no reply" in text or "corrupt reply" in text:
            return f"valve link not answering: {text}"
        return f"valve link error: {text}"
    if isinstance(exc, DeviceError):
        return f"device error: {exc}"
    return f"exception: {type(exc).__name__}: {exc}"


def check_sample(
    rig,
    plan,
    st,
    cal,
    mon,
    force,
    *,
    judge_ages: bool = True,
    preceded_by: str | None = None,
    host_age=None,
) -> None:
    """Raise Abort if this sample (valve telemetry st, calibrator, monitor, force) is unsafe.

    A fault the firmware latched is checked first and named with what preceded it
    (preceded_by, e.g. "host stalled 1.2 s at t=8.1 s"). judge_ages=False (just after a
    host stall) leaves out the data-age checks: the readers have not caught up yet.
    host_age(age_s) -> the part of a device's silence during which the host ran (the
    runner's stall watch); an age is judged on that, read after the age itself."""
    from rig.host_health import firmware_fault_reason

    def judged(age: float) -> float:
        if host_age is None or math.isinf(age):
            return age
        return host_age(age)

    valve = rig.valve
    if getattr(valve, "error", None):
        raise Abort(f"valve link lost: {valve.error}")
    link = getattr(valve, "link", None)
    if link is not None and not getattr(link, "alive", True):
        raise Abort(f"valve link lost: {getattr(link, '_dead', None) or 'closed'}")
    # the firmware's own verdict first: a fault it latched is the cause of what follows
    if st is not None and (st.faults or st.state.upper().startswith("F")):
        raise Abort(firmware_fault_reason(st.faults, preceded_by))
    age = valve.age_s()
    if judge_ages and age > plan.silent_s and (age := judged(age)) > plan.silent_s:
        raise Abort(f"device silent: valve link sent no telemetry for {_silence(age)}")
    if rig.calibrator is not None:
        if getattr(rig.calibrator, "error", None):
            raise Abort(f"device silent: {rig.calibrator.error}")
        cage = rig.calibrator.age_s()
        if judge_ages and cage > plan.stale_s and (cage := judged(cage)) > plan.stale_s:
            bad = rig.calibrator.stats.lines_bad
            raise Abort(
                f"stale calibrator: no valid reading for {_silence(cage)} ({bad} unparsable lines)"
            )
    limit = plan.limit_kPa + OVERPRESSURE_MARGIN_KPA
    if cal is not None and cal > limit:
        raise Abort(
            f"overpressure: calibrator reads {num(cal)} kPa, host limit {plan.limit_kPa:g} kPa"
        )
    if mon is not None and mon > limit + MONITOR_EXTRA_MARGIN_KPA:
        raise Abort(
            f"overpressure: valve monitor reads {num(mon)} kPa, host limit {plan.limit_kPa:g} kPa"
        )
    fs = rig.force
    if fs is not None:
        if getattr(fs, "error", None):
            raise Abort(f"device silent: {fs.error}")
        fage = fs.age_s()
        if judge_ages and fage > plan.silent_s and (fage := judged(fage)) > plan.silent_s:
            raise Abort(f"device silent: force sensor sent nothing for {_silence(fage)}")
        if force is not None and abs(force) > plan.force_limit_N:
            raise Abort(f"force over range: {num(force)} N, limit {plan.force_limit_N:g} N")


def wait_for_devices(rig, timeout_s: float = 3.0) -> None:
    """Before arming: every streaming device has sent its first reading."""
    devices = [("valve link", rig.valve)]
    devices += [
        (n, d)
        for n, d in (("calibrator", rig.calibrator), ("force sensor", rig.force))
        if d is not None
    ]
    deadline = time.monotonic() + timeout_s
    while True:
        missing = [n for n, d in devices if d.latest() is None]
        if not missing:
            return
        if time.monotonic() > deadline:
            raise Abort(
                f"device silent: no reading from the {', '.join(missing)} "
                f"within {timeout_s:g} s of the start"
            )
        time.sleep(0.02)


class VentWatch:
    """What was seen after a vent request: the chamber below a stated level within a
    stated time, on the calibrator (the valve monitor where there is none).

        vw = VentWatch(has_calibrator=rig.calibrator is not None, requested=ok)
        while not vw.done(): vw.see(calibrator_kPa, monitor_kPa); sleep
        vw.record()   # the manifest's `vent`;  vw.confirmed;  vw.reason()
    """

    def __init__(
        self,
        *,
        has_calibrator: bool,
        requested: bool,
        threshold_kPa: float = VENT_CONFIRM_KPA,
        monitor_threshold_kPa: float = VENT_CONFIRM_MONITOR_KPA,
        within_s: float = VENT_CONFIRM_S,
        clock=time.monotonic,
    ):
        self.clock = clock
        self.t0 = clock()
        self.requested = requested
        self.has_calibrator = has_calibrator
        self.cal_threshold = threshold_kPa
        self.mon_threshold = monitor_threshold_kPa
        self.within_s = within_s
        self.confirmed = False
        self.after_s: float | None = None
        self.last_kPa: float | None = None
        self.source: str | None = None
        self.request_error: str | None = None

    @property
    def threshold_kPa(self) -> float:
        return self.mon_threshold if self.source == "valve monitor" else self.cal_threshold

    def see(self, cal: float | None, mon: float | None) -> bool:
        """One look at the chamber; True once confirmed."""
        if self.confirmed:
            return True
        cal = None if cal is None or not math.isfinite(cal) else cal
        mon = None if mon is None or not math.isfinite(mon) else mon
        if cal is not None:
            self.source, self.last_kPa = "calibrator", cal
        elif mon is not None and (not self.has_calibrator or self.source != "calibrator"):
            # the monitor stands in only where there is no calibrator reading at all
            self.source, self.last_kPa = "valve monitor", mon
        else:
            return False
        self.after_s = self.clock() - self.t0
        if self.last_kPa < self.threshold_kPa:
            self.confirmed = True
        return self.confirmed

    def done(self) -> bool:
        return self.confirmed or self.clock() - self.t0 >= self.within_s

    def reason(self) -> str | None:
        """None when confirmed; else the one line the run records."""
        if self.confirmed:
            return None
        waited = self.clock() - self.t0
        if self.last_kPa is None:
            return (
                f"vent requested, not confirmed: no pressure reading in {waited:.1f} s "
                "after the vent"
            )
        return (
            f"vent requested, not confirmed: chamber still {num(self.last_kPa)} kPa "
            f"after {waited:.1f} s ({self.source})"
        )

    def record(self) -> dict:
        out = {
            "requested": self.requested,
            "confirmed": self.confirmed,
            "after_s": None if self.after_s is None else round(self.after_s, 3),
            "last_kPa": None if self.last_kPa is None else round(self.last_kPa, 3),
            "source": self.source,
            "threshold_kPa": self.threshold_kPa,
            "within_s": self.within_s,
        }
        if self.request_error:
            out["request_error"] = self.request_error
        return out
