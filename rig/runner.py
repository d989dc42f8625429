"""The runner executes a plan on a rig and owns safety.

    result = run_plan(rig, plan, out_dir, progress=True)
    result.path, result.status ("complete" | "aborted"), result.reason

A rig is anything with: valve (Valve API), calibrator (PressureCalibrator API or None),
force (latest()/age_s() or None), camera (grab() or None), angle_fn (image -> (ok, angle,
info) or None), firmware (dict), calibration (dict), describe().

Safety, checked at every sample (plan.sample_hz) by rig.safety.check_sample: the host
limit (plan.limit_kPa, default 30 kPa) on the calibrator and the valve monitor; a firmware
FAULT; a valve link or force sensor silent for plan.silent_s; calibrator data older than
plan.stale_s; a force above plan.force_limit_N; here: a valve that does not reach its
setpoint within the settle time. Each, and Ctrl-C or any exception, ends the run: the
valve is vented (and the venting logged for a moment), the reason goes into the manifest,
the files are flushed. The valve-calibration fit is rig.valve_calibration; the command
line (`softbend ramp` / `block`) is rig.commands._run.
"""

from __future__ import annotations

import math
import statistics
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from rig.host_health import StallWatch, firmware_fault_reason
from rig.plans import Plan, Step
from rig.runs import RunWriter
from rig.safety import Abort, check_sample, classify_exception, wait_for_devices
from rig.valve_calibration import calibration_table, fit_valve_calibration

HEARTBEAT_S = 0.15  # the firmware's host-silence watchdog defaults to 500 ms
FRESH_S = 0.3  # readings older than this are left out of samples and step means
OUTER_LOOP_KI = 3.0  # 1/s: integral gain of the calibrator outer loop
STALL_GRACE_S = 0.5  # after a host stall the readers catch up this long before ages count
CAUSE_WINDOW_S = 5.0  # a stall this recent is named as what preceded a firmware fault
LEASE_S = 2.0  # the link heartbeats on its own this long after the loop's last sample


@dataclass
class RunResult:
    path: object
    status: str
    reason: str | None
    steps: list = field(default_factory=list)
    summary: dict = field(default_factory=dict)


def _fmt(v, spec=".2f", empty="  -  "):
    return empty if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


class Runner:
    def __init__(
        self,
        rig,
        plan: Plan,
        out_dir,
        *,
        design: dict | None = None,
        progress: bool = True,
        stream=None,
        on_step=None,
        log=None,
        start_step: int = 0,
        resumes: dict | None = None,
        manifest_extra: dict | None = None,
        control=None,
    ):
        self.rig = rig
        self.manifest_extra = manifest_extra  # top-level manifest keys (meta, design source)
        self.plan = plan.validate()
        self.out_dir = out_dir
        self.design = design
        self.progress = progress
        self.stream = stream or sys.stderr
        self.on_step = on_step  # callback(step, runner) before each step (tests, fault timing)
        self.log = log
        self.start_step = start_step  # --resume: the plan's steps before this are done
        self.resumes = resumes  # the manifest's link to the run this one continues
        # control: the live page (rig.live.LiveProcess): before_step(step, runner) at each
        # step boundary (pause), abort_reason() names an abort that came as SIGINT
        self.control = control
        self.writer: RunWriter | None = None
        self.setpoint_kPa = 0.0
        self.command_kPa = 0.0
        self.correction_kPa = 0.0
        self.step: Step | None = None
        self._last_cmd_sent = -1.0
        self._last_cmd_t = 0.0
        self._hist: deque = deque(maxlen=4000)  # (t, monitor, calibrator, force)
        self._last_angle: float | None = None
        self._bar = None
        self._last_status = 0.0
        self._armed = False
        self.commanding = True
        self.rows: list[dict] = []
        self.vented = False
        self.cal_points: list[tuple] = []
        self.stall_watch = StallWatch()

    # -- helpers ----------------------------------------------------------------------------
    def event(self, level: str, msg: str) -> None:
        if self.writer:
            self.writer.event(level, msg)
        if self.log:
            self.log(level, msg)

    @property
    def valve_min_kPa(self) -> float:
        return float(getattr(self.rig.valve, "min_kPa", 5.0))

    def _send_command(self, kPa: float, force: bool = False) -> None:
        kPa = max(0.0, min(kPa, self.plan.limit_kPa - 0.1))
        kPa = round(kPa, 1)  # the firmware takes tenths of a kPa
        now = time.monotonic()
        if force or abs(kPa - self._last_cmd_sent) >= 0.05:
            self.rig.valve.set_pressure_kPa(kPa)
            self._last_cmd_sent = kPa
            self._last_cmd_t = now
        elif now - self._last_cmd_t >= HEARTBEAT_S and self._link() is None:
            # a twin without a link; over a link its own thread heartbeats (renew_lease)
            self.rig.valve.heartbeat()
            self._last_cmd_t = now
        self.command_kPa = kPa

    def _calibrator_kPa(self) -> float | None:
        """The calibrator's reading if it is fresh; a stale one is not logged as a sample."""
        cal = self.rig.calibrator
        if cal is None:
            return None
        r = cal.latest()
        if r is None or time.monotonic() - r.t > FRESH_S:
            return None
        return r.pressure_kPa

    def _force(self) -> float | None:
        f = self.rig.force
        if f is None:
            return None
        r = f.latest()
        if r is None or time.monotonic() - r[0] > FRESH_S:
            return None
        return r[1]

    # -- one sample: read, log, check safety, correct -------------------------------------
    def tick(self, dt: float, safety: bool = True) -> None:
        rig, plan, w = self.rig, self.plan, self.writer
        st = self._valve_state()
        cal = self._calibrator_kPa()
        force = self._force()
        now = time.monotonic()
        mon = st.monitor_kPa if st else None
        self._hist.append((now, mon, cal, force))
        w.sample(
            step=self.step.index if self.step else None,
            setpoint_kPa=self.setpoint_kPa,
            command_counts=st.command_counts if st else None,
            valve_monitor_kPa=mon,
            calibrator_kPa=cal,
            force_N=force,
            state=st.state if st else None,
            faults="|".join(st.faults) if st and st.faults else "",
        )
        self._status(cal, mon, force, st)
        if not safety:
            return
        check_sample(
            rig,
            plan,
            st,
            cal,
            mon,
            force,
            # right after a host stall every reading is old because the host did not run,
            # not because a device fell silent: the readers catch up before ages count
            judge_ages=self.stall_watch.recent(STALL_GRACE_S) is None,
            preceded_by=self._preceded_by(st.faults if st else ()),
        )
        if not self.commanding:
            return  # vented on purpose: watch, do not command
        # the outer loop: integrate the calibrator's error into the valve command
        corr_on = (
            plan.outer_loop
            and cal is not None
            and self.setpoint_kPa >= self.valve_min_kPa
            and rig.calibrator.age_s() < 0.5
        )
        dt = min(dt, 2.0 / plan.sample_hz)  # a stall is not time the loop saw the error
        if corr_on:
            err = self.setpoint_kPa - cal
            # conditional integration: not during the transient of a new setpoint (windup)
            if abs(err) < 3.0:
                self.correction_kPa += OUTER_LOOP_KI * err * dt
            self.correction_kPa = max(-10.0, min(10.0, self.correction_kPa))
        cmd = self.setpoint_kPa + (self.correction_kPa if plan.outer_loop else 0.0)
        if self.setpoint_kPa < self.valve_min_kPa:
            cmd = self.setpoint_kPa
        elif cal is not None and cal < self.valve_min_kPa - 0.5:
            # The chamber is below the valve's minimum (it was vented, or starts from 0): the
            # valve exhausts for any command under its minimum, so a negative correction
            # learned on the way down would hold it shut for good (the integrator does not
            # run on errors this large). Command at least the setpoint until it opens.
            self.correction_kPa = max(self.correction_kPa, 0.0)
            cmd = max(cmd, self.setpoint_kPa + 0.5)
        else:
            # far below its minimum set pressure the valve exhausts: do not correct into that
            cmd = max(cmd, self.valve_min_kPa - 1.0)
        try:
            self._send_command(cmd)
        except Exception as exc:
            # a refused command (ERR 6 state) is what a latched firmware fault looks like
            # from here: ask the firmware and name the fault rather than the refusal
            reason = self._firmware_fault_now()
            if reason:
                raise Abort(reason) from exc
            raise

    def _link(self):
        return getattr(self.rig.valve, "link", None)

    def _renew_link_lease(self) -> None:
        """The link heartbeats by itself (its own thread, not this loop) while the lease
        holds: a slow sample does not trip the firmware, a hung loop still does."""
        renew = getattr(self._link(), "renew_lease", None)
        if renew is not None:
            renew(LEASE_S)

    def _valve_state(self):
        """The valve's telemetry if it is fresh and the link is alive; else None (a sample
        after a link loss does not repeat the last state as if it had been read)."""
        valve = self.rig.valve
        link = getattr(valve, "link", None)
        if link is not None and not getattr(link, "alive", True):
            return None
        st = valve.latest()
        if st is None or time.monotonic() - st.t > FRESH_S:
            return None
        return st

    def _preceded_by(self, faults=()) -> str | None:
        """What the host saw before a firmware fault: its own stall, its loop held up, or
        (for the host watchdog) that it did write in time, so the line or the controller
        delayed what it wrote."""
        stall = self.stall_watch.recent(CAUSE_WINDOW_S)
        if stall:
            return stall.describe()
        gap = getattr(self, "_loop_gap", None)
        if gap and time.monotonic() - gap[2] <= CAUSE_WINDOW_S:
            return f"the run loop was held up {gap[1]:.1f} s at t={gap[0]:.1f} s"
        silence = getattr(self._link(), "longest_tx_silence", None)
        if silence is not None and "host-watchdog" in (faults or ()):
            s = silence(CAUSE_WINDOW_S)
            wd_s = (getattr(self._link(), "identify", {}) or {}).get("watchdog_ms", 500) / 1000
            if s >= wd_s:
                return f"the link wrote nothing for {s:.2f} s (the link process did not run)"
            return (
                f"no host stall: the host wrote at least every {s:.2f} s; the line or the "
                "controller delayed it"
            )
        return None

    def _firmware_fault_now(self) -> str | None:
        """Ask the firmware (a fresh ST reply); the fault reason if it latched one."""
        try:
            status = self.rig.valve.status()
        except Exception:
            return None
        state = str(status.get("state", ""))
        faults = status.get("fault_names") or status.get("faults") or []
        if isinstance(faults, int):
            from rig.link.protocol import fault_names

            faults = fault_names(faults)
        if state.upper().startswith("F") or faults:
            return firmware_fault_reason(faults, self._preceded_by(faults))
        return None

    def _status(self, cal, mon, force, st) -> None:
        if not self._bar:
            return
        now = time.monotonic()
        if now - self._last_status < 0.25:
            return
        self._last_status = now
        s = self.step
        text = (
            f"set {self.setpoint_kPa:5.2f}  P {_fmt(cal, '5.2f')} kPa  mon {_fmt(mon, '5.2f')}"
            f"  angle {_fmt(self._last_angle, '5.1f')} deg  F {_fmt(force, '5.2f')} N"
            f"  {st.state if st else '?'}" + (f"  {s.direction}" if s else "")
        )
        self._bar.set_postfix_str(text, refresh=True)

    def wait(self, seconds: float, until=None) -> bool:
        """Tick for `seconds` (or until `until()` is true); True if `until` ended it."""
        period = 1.0 / self.plan.sample_hz
        end = time.monotonic() + seconds
        last = time.monotonic()
        while True:
            now = time.monotonic()
            self.stall_watch.poke()  # the stall-watch thread pokes too; either sees a gap
            self._renew_link_lease()
            prev = getattr(self, "_last_loop_t", None)  # across waits: a step's own work too
            if prev is not None and now - prev > LEASE_S:
                self._loop_gap = (self.writer.elapsed_s() - (now - prev), now - prev, now)
            self._last_loop_t = now
            self.tick(now - last)
            last = now
            if until is not None and until():
                return True
            if now >= end:
                return False
            time.sleep(max(0.0, min(period - (time.monotonic() - now), end - now)))

    def _window(self, seconds: float, idx: int) -> list[float]:
        """Values of column idx over the last `seconds` of samples."""
        if not self._hist:
            return []
        cut = self._hist[-1][0] - seconds
        return [h[idx] for h in self._hist if h[0] >= cut and h[idx] is not None]

    # -- frames and angle ---------------------------------------------------------------------
    def grab(self):
        """One frame and its angle: (angle_deg|None, ok|None, frame, t_s).

        Rendering or reading a frame and measuring it take a while; they run in a worker
        thread while this one keeps sampling and checking safety."""
        box: dict = {}

        def work():
            # at the process's own priority: a thread niced down here held the interpreter
            # lock while descheduled under load, and the sampler waited behind it (the
            # link itself is in its own process, rig.link.process)
            try:
                frame = self.rig.camera.grab()
                box["t_s"] = self.writer.elapsed_s()
                box["frame"] = frame
                if self.plan.angle and self.rig.angle_fn is not None:
                    box["angle"] = self.rig.angle_fn(frame.image)
            except BaseException as exc:  # handed to the main thread
                box["error"] = exc

        th = threading.Thread(target=work, name="frame", daemon=True)
        th.start()
        period = 1.0 / self.plan.sample_hz
        while th.is_alive():
            self.wait(period, until=lambda: not th.is_alive())
        if "error" in box:
            raise box["error"]
        angle, ok = None, None
        if "angle" in box:
            ok, angle, info = box["angle"]
            if not ok:
                self.event(
                    "WARNING", f"step {self.step.index}: angle not measured ({info.get('error')})"
                )
        return angle, ok, box["frame"], box["t_s"]

    def save_frame(self, frame, t_s) -> str:
        import cv2

        path = self.writer.frame_path(self.step.index, t_s)
        if not cv2.imwrite(str(path), frame.image):
            raise Abort(f"cannot write frame {path}")
        return self.writer.relative(path)

    # -- one step ------------------------------------------------------------------------------
    def run_step(self, step: Step, prev_kPa: float) -> dict:
        plan = self.plan
        sp = step.setpoint_kPa
        self.step = step
        t_start = self.writer.elapsed_s()
        if plan.profile == "linear" and sp != prev_kPa:
            travel = abs(sp - prev_kPa) / plan.rate_kPa_per_s
            t0 = time.monotonic()
            period = 1.0 / plan.sample_hz
            while (el := time.monotonic() - t0) < travel:
                self.setpoint_kPa = prev_kPa + (sp - prev_kPa) * el / travel
                self.wait(period)
        self.setpoint_kPa = sp
        reachable = sp >= self.valve_min_kPa or sp == 0.0
        t_step = time.monotonic()
        s = plan.settle

        def pressure_ok() -> bool:
            if time.monotonic() - t_step < max(plan.dwell_s, s.window_s):
                return False
            if not reachable:
                return True  # below the valve's minimum: just dwell (logged unsettled)
            vals = self._window(s.window_s, 2) or self._window(s.window_s, 1)
            if len(vals) < 3:
                return False
            # on target and flat: the mean and the spread within the tolerance
            flat = max(vals) - min(vals) <= s.tolerance_kPa
            if plan.kind == "valve-calibration":
                return flat  # the open-loop valve settles wherever it settles: that is the data
            return flat and abs(statistics.fmean(vals) - sp) <= s.tolerance_kPa

        settled = self.wait(s.max_wait_s, until=pressure_ok)
        if reachable and not settled:
            vals = self._window(s.window_s, 2) or self._window(s.window_s, 1)
            got = statistics.fmean(vals) if vals else float("nan")
            # Not tracking: it did not make half the move it was asked for (a valve stuck
            # at the last step is a whole step off), and is more than 1 kPa off; never
            # more than track_limit_kPa. A healthy valve is within the tolerance here.
            limit = min(s.track_limit_kPa, max(1.0, 0.5 * abs(sp - prev_kPa)))
            if not vals or abs(got - sp) > limit:
                raise Abort(
                    f"valve not tracking: setpoint {sp:g} kPa, chamber {got:.2f} kPa "
                    f"after {s.max_wait_s:g} s (stuck valve or leak?)"
                )
            self.event(
                "WARNING", f"step {step.index}: not settled at {sp:g} kPa (chamber {got:.2f} kPa)"
            )
        if not reachable:
            settled = False
            self.event(
                "INFO",
                f"step {step.index}: {sp:g} kPa is below the valve's "
                f"{self.valve_min_kPa:g} kPa minimum; dwell only",
            )
        angle = ok = frame = None
        if self.rig.camera is not None and (plan.frames or plan.angle):
            angle, ok, fr, t_fr = self.grab()
            if plan.angle and self.rig.angle_fn is not None:
                # settled in angle: two successive frames agree (bounded by max_wait)
                t_a = time.monotonic()
                while True:
                    self.wait(0.15)
                    a2, ok2, fr, t_fr = self.grab()
                    stable = (
                        angle is not None
                        and a2 is not None
                        and abs(a2 - angle) < s.angle_change_deg
                    )
                    angle, ok = a2, ok2
                    if stable or time.monotonic() - t_a > s.max_wait_s:
                        settled = settled and stable
                        break
            if plan.frames:
                frame = self.save_frame(fr, t_fr)
        self._last_angle = angle if angle is not None else self._last_angle
        cal_vals = self._window(s.window_s, 2)
        mon_vals = self._window(s.window_s, 1)
        f_vals = self._window(s.window_s, 3)
        row = {
            "step": step.index,
            "cycle": step.cycle,
            "direction": step.direction,
            "setpoint_kPa": sp,
            "valve_monitor_kPa": statistics.fmean(mon_vals) if mon_vals else None,
            "calibrator_kPa": statistics.fmean(cal_vals) if cal_vals else None,
            "calibrator_std_kPa": statistics.pstdev(cal_vals) if len(cal_vals) > 1 else None,
            "angle_deg": angle,
            "angle_ok": ok,
            "force_N": statistics.fmean(f_vals) if f_vals else None,
            "settled": bool(settled),
            "t_start_s": round(t_start, 3),
            "t_end_s": round(self.writer.elapsed_s(), 3),
            "frame": frame,
        }
        st = self.rig.valve.latest()
        row["_command_counts"] = st.command_counts if st else None
        row["_monitor_counts"] = getattr(st, "monitor_counts", None) if st else None
        self.writer.step(row)
        self.rows.append(row)
        return row

    # -- the run ---------------------------------------------------------------------------------
    def run(self) -> RunResult:
        rig, plan = self.rig, self.plan
        steps = plan.steps()[self.start_step :]
        self.writer = w = RunWriter(
            self.out_dir,
            plan.kind,
            plan=plan.to_dict(),
            rig=rig.describe(),
            firmware=dict(getattr(rig, "firmware", {}) or {}),
            calibration=dict(getattr(rig, "calibration", {}) or {}),
            design=self.design or {},
            # the virtual rig says so (virtual, specimen); the command adds meta; --resume
            extra={
                **getattr(rig, "manifest_extra", dict)(),
                **(self.manifest_extra or {}),
                **({"resumes": self.resumes} if self.resumes else {}),
            },
        )
        if self.resumes:
            self.event(
                "INFO",
                f"resumes run {self.resumes.get('run_id')} from step {self.start_step} "
                f"({self.resumes.get('path')})",
            )
        if self.progress:
            from tqdm import tqdm

            self._bar = tqdm(
                total=len(steps),
                desc=plan.kind,
                unit="step",
                file=self.stream,
                dynamic_ncols=True,
                leave=True,
            )
        status, reason, interrupted = "complete", None, False
        self.stall_watch = StallWatch(clock=w.elapsed_s, on_stall=self._on_stall).start()
        cal = rig.calibrator
        old_hook = getattr(cal, "on_bad_line", None) if cal is not None else None
        if cal is not None and hasattr(cal, "on_bad_line"):
            cal.on_bad_line = self._bad_calibrator_line
        try:
            wait_for_devices(rig)
            rig.valve.arm()
            self._armed = True
            self.event("INFO", f"armed; {len(steps)} steps; host limit {plan.limit_kPa:g} kPa")
            prev = 0.0
            for step in steps:
                if self.control:
                    self.control.before_step(step, self)
                if self.on_step:
                    self.on_step(step, self)
                self.run_step(step, prev)
                prev = step.setpoint_kPa
                if self._bar:
                    self._bar.update(1)
            if plan.kind == "valve-calibration":
                self.finish_calibration()
        except Abort as exc:
            status, reason = "aborted", str(exc)
        except KeyboardInterrupt:
            reason = (self.control and self.control.abort_reason()) or (
                "interrupted by the operator (Ctrl-C)"
            )
            status, interrupted = "aborted", True
        except Exception as exc:
            status, reason = "aborted", classify_exception(exc)
        finally:
            if self._bar:
                self._bar.close()
                self._bar = None
            self.shutdown(status, reason)
            self.stall_watch.stop()
            renew = getattr(self._link(), "renew_lease", None)
            if renew is not None:
                renew(None)  # between runs the link heartbeats by itself again
            if cal is not None and hasattr(cal, "on_bad_line"):
                cal.on_bad_line = old_hook
        if interrupted:
            raise KeyboardInterrupt
        return RunResult(w.path, status, reason, self.rows, self.summary())

    def _on_stall(self, stall) -> None:
        self.event(
            "WARNING",
            f"{stall.describe()}: no thread of the host ran (machine load, SIGSTOP or one "
            f"long call); the link process heartbeats on for its {LEASE_S:g} s lease, then "
            "the firmware's host watchdog vents after 0.5 s",
        )

    def _bad_calibrator_line(self, line: bytes) -> None:
        """Unparsable calibrator lines go to events.log: the first five, then every 100th."""
        self._bad_lines = getattr(self, "_bad_lines", 0) + 1
        n = self._bad_lines
        if n <= 5 or n % 100 == 0:
            self.event("WARNING", f"calibrator line rejected (#{n}): {line[:40]!r}")

    def shutdown(self, status: str, reason: str | None) -> None:
        """Vent, log the venting for a moment, disarm, write the manifest."""
        w = self.writer
        self.setpoint_kPa = 0.0
        self.commanding = False
        self.step = None
        if status == "aborted":
            self.event("ERROR", f"ending the run: {reason}")
        try:
            self.rig.valve.vent()
            self.vented = True
        except Exception as exc:
            self.event(
                "ERROR",
                f"host vent failed ({type(exc).__name__}: {exc}); the firmware vents on its "
                "own when the host falls silent (watchdog) or loses power",
            )
            self.vented = False
        # keep logging while the chamber empties (at most 1 s), never re-commanding
        t_end = time.monotonic() + 1.0
        try:
            while time.monotonic() < t_end:
                self.tick(0.0, safety=False)
                cal = self._calibrator_kPa()
                if cal is not None and cal < 0.5:
                    break
                time.sleep(1.0 / self.plan.sample_hz)
        except Exception:
            pass
        try:
            self.rig.valve.disarm()
            time.sleep(0.1)  # let the telemetry show the disarmed state in the last sample
            self.tick(0.0, safety=False)
        except Exception:
            pass
        w.update(vented=self.vented, summary=self.summary(), final=self._final_state())
        w.finish(status, reason)

    def _final_state(self) -> dict:
        """The end state as read now: a fresh ST reply, or "unknown (link lost)"."""
        final = {"calibrator_kPa": self._calibrator_kPa()}
        try:
            status = self.rig.valve.status()
            final["valve_state"] = str(status.get("state"))
            final["command_counts"] = status.get("command_counts")
            final["valve_state_source"] = "status reply at the end"
        except Exception as exc:
            lost = "link lost" if self._link_lost() else f"no reply: {type(exc).__name__}"
            final["valve_state"] = f"unknown ({lost})"
            final["command_counts"] = None
            final["valve_state_source"] = None
        return final

    def _link_lost(self) -> bool:
        valve = self.rig.valve
        link = getattr(valve, "link", None)
        if link is not None:
            return not getattr(link, "alive", True)
        return bool(getattr(valve, "unplugged", False) or getattr(valve, "error", None))

    def summary(self) -> dict:
        rows = [r for r in self.rows if r.get("calibrator_kPa") is not None]
        track = [
            abs(r["calibrator_kPa"] - r["setpoint_kPa"])
            for r in rows
            if r["setpoint_kPa"] >= self.valve_min_kPa
        ]
        planned = len(self.plan.steps()) - self.start_step
        out = {"steps_done": len(self.rows), "steps_planned": planned}
        if track:
            out["tracking_error_max_kPa"] = round(max(track), 3)
            out["tracking_error_mean_kPa"] = round(statistics.fmean(track), 3)
        ang = [r for r in self.rows if r.get("angle_deg") is not None]
        if ang:
            out["angles_measured"] = len(ang)
            out["angle_max_deg"] = round(max(r["angle_deg"] for r in ang), 2)
        f = [r["force_N"] for r in self.rows if r.get("force_N") is not None]
        if f:
            out["force_max_N"] = round(max(f), 3)
        if self.cal_points:
            out["calibration_points"] = len(self.cal_points)
        if getattr(self.rig, "calibrator", None) is not None:
            out["calibrator_lines_bad"] = self.rig.calibrator.stats.lines_bad
        out.update(self.stall_watch.summary())
        link = self._link()
        if link is not None:
            # the longest the link wrote nothing: the margin to the firmware's 0.5 s watchdog
            stats = getattr(link, "stats", None) or {}
            gap = stats.get("tx_gap_max_s")
            if gap is not None:
                out["link_tx_gap_max_s"] = round(gap, 3)
            # the link's own latest wake-up: seconds here mean the whole machine stopped
            late = stats.get("hb_late_max_s")
            if late is not None:
                out["link_late_max_s"] = round(late, 3)
        return out

    # -- valve calibration ---------------------------------------------------------------------
    def finish_calibration(self) -> None:
        """Fit command counts and monitor counts against the calibrator; store in EEPROM."""
        self.cal_points, fit = fit_valve_calibration(self.rows, self.valve_min_kPa)
        brief = {k: v for k, v in fit.items() if k != "points"}
        self.event("INFO", f"valve calibration fit: {brief}")
        table = calibration_table(fit)
        stored = None
        if self.plan.write_calibration and len(table) == 4:
            # the firmware takes a calibration only while disarmed: vent, wait, disarm
            self.setpoint_kPa = 0.0
            self.commanding = False
            self.rig.valve.vent()
            self.wait(0.5, until=lambda: (self._calibrator_kPa() or 0.0) < 0.5)
            self.rig.valve.disarm()
            self.rig.valve.write_calibration(table)
            try:
                stored = self.rig.valve.read_calibration()
            except Exception:
                stored = None
            self.event("INFO", f"calibration written to the firmware EEPROM: {table}")
        self.writer.update(calibration={"fit": fit, "written": stored if stored else None})


def run_plan(rig, plan: Plan, out_dir, **kw) -> RunResult:
    return Runner(rig, plan, out_dir, **kw).run()
