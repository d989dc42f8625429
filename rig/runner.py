"""The runner executes a plan on a rig and owns safety.

(About 670 lines, over the 600 goal: the step loop, its sampling and its safety checks are
one sequence; the settle rule, outer loop, frame taking, kinds and the shutdown are
rig/settle.py, rig/outer_loop.py, rig/frames.py, rig/kinds.py, rig/shutdown.py.)

    result = run_plan(rig, plan, out_dir, progress=True)
    result.path, result.status ("complete" | "aborted"), result.reason

A rig is anything with: valve (Valve API), calibrator (PressureCalibrator API or None),
force (latest()/age_s() or None), camera (grab() or None), angle_fn (image -> (ok, angle,
info) or None), firmware (dict), calibration (dict), describe().

The engine's parts, each readable and testable alone:

- the step loop (here: `Runner.run`, `run_step`, `wait`, `tick`): sample, check, command
- the settle rule (rig.settle): distinct readings in a window, the kind's rule, tracking
- the outer loop (rig.outer_loop.OuterLoop): the valve command from the calibrator
- the frame taker (rig.frames.FrameTaker): fresh frames, bounded in time, the angle test
- the kinds of test (rig.kinds): a kind's settle rule, its finish step (the valve
  calibration's fit), its after-step hook (a precondition that stops once converged) and
  its summary live with the kind; a new kind needs no edit here
- safety (rig.safety.check_sample, VentWatch) and the host's own health (rig.host_health)

Safety, checked at every sample (plan.sample_hz) by rig.safety.check_sample: the host
limit (plan.limit_kPa, default 30 kPa) on the calibrator and the valve monitor; a firmware
FAULT; a valve link or force sensor silent for plan.silent_s; calibrator data older than
plan.stale_s; a force above plan.force_limit_N; here: a valve that does not reach its
setpoint within the settle time, a camera that gives no frame within the frame timeout
(rig.frames.FRAME_TIMEOUT_S, 10 s). Each, and Ctrl-C or any exception, ends the run: the
valve is vented and the chamber watched until the calibrator (or the valve monitor) shows
it empty (the manifest's `vent`: what was seen, not what was asked), the reason goes into
the manifest, the files are flushed. While the run shuts down a second Ctrl-C (or a live
page's abort) is held until the manifest is written; the first reason is kept.

Time the host itself was stopped (SIGSTOP, the machine's load; rig.host_health.StallWatch)
is not counted against the devices or the settle wait: a stop inside the link's lease rides
through, a longer one is named by the firmware's vent ("firmware vented: host watchdog
(host stalled 8.0 s at t=...)"). The command line (`softbend ramp` / `block`) is
rig.commands._run.
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from dataclasses import dataclass, field

from rig.frames import FRAME_TIMEOUT_S, FrameTaker, save_frame
from rig.host_health import StallWatch, firmware_fault_reason
from rig.kinds import kind_of
from rig.outer_loop import OuterLoop
from rig.plans import Plan, Step
from rig.runs import RunWriter
from rig.safety import (
    Abort,
    check_sample,
    classify_exception,
    num,
    wait_for_devices,
)
from rig.settle import MIN_READINGS, History, Sample, pressure_settled, tracking_failure
from rig.shutdown import RunShutdown, _HoldSigint

HEARTBEAT_S = 0.15  # the firmware's host-silence watchdog defaults to 500 ms
FRESH_S = 0.3  # readings older than this are left out of samples and step means
STALL_GRACE_S = 0.5  # after a host stall the readers catch up this long before ages count
CAUSE_WINDOW_S = 5.0  # a stall this recent is named as what preceded a firmware fault
STALL_EXPLAINS_S = 0.5  # a host stall explains a loop gap at most this much longer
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


def _valve_reading_id(st):
    """A valve telemetry line's own identity: the firmware's t= where the state carries it,
    else the time the link read the line (one per line)."""
    if st is None:
        return None
    t_mcu = getattr(st, "t_mcu_ms", None)
    return ("mcu", t_mcu) if t_mcu is not None else st.t


class Runner(RunShutdown):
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
        frame_timeout_s: float | None = None,
    ):
        self.rig = rig
        self.manifest_extra = manifest_extra  # top-level manifest keys (meta, design source)
        self.plan = plan.validate()
        self.kind = kind_of(self.plan)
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
        self.frame_timeout_s = float(
            frame_timeout_s or getattr(self.plan, "frame_timeout_s", None) or FRAME_TIMEOUT_S
        )
        self.writer: RunWriter | None = None
        self.setpoint_kPa = 0.0
        self.command_kPa = 0.0
        self.outer = OuterLoop(self.plan.outer_loop, self.valve_min_kPa)
        self.step: Step | None = None
        self._last_cmd_sent = -1.0
        self._last_cmd_t = 0.0
        self.hist = History(maxlen=4000)
        self._last_angle: float | None = None
        self._bar = None
        self._last_status = 0.0
        self._armed = False
        self.commanding = True
        self.shutting_down = False
        self.rows: list[dict] = []
        self.vented = False
        self.vent_record: dict | None = None
        self.cal_points: list[tuple] = []
        self.stall_watch = StallWatch()
        self.frames: FrameTaker | None = None
        self._last_loop_t: float | None = None
        self._loop_gap = None
        self._held = _HoldSigint()

    @property
    def correction_kPa(self) -> float:
        return self.outer.correction_kPa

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

    def _calibrator_reading(self):
        """The calibrator's latest Reading if it is fresh; else None."""
        cal = self.rig.calibrator
        if cal is None:
            return None
        r = cal.latest()
        if r is None or time.monotonic() - r.t > FRESH_S:
            return None
        return r

    def _calibrator_kPa(self) -> float | None:
        """The calibrator's reading if it is fresh; a stale one is not logged as a sample."""
        r = self._calibrator_reading()
        return None if r is None else r.pressure_kPa

    def _force_reading(self):
        f = self.rig.force
        if f is None:
            return None
        r = f.latest()
        if r is None or time.monotonic() - r[0] > FRESH_S:
            return None
        return r

    def _force(self) -> float | None:
        r = self._force_reading()
        return None if r is None else r[1]

    def _host_age(self, age_s: float) -> float:
        """The part of a device's silence of age_s during which the host ran."""
        return max(0.0, age_s - self.stall_watch.stalled_s(age_s))

    # -- one sample: read, log, check safety, correct -------------------------------------
    def tick(self, dt: float, safety: bool = True) -> None:
        rig, plan, w = self.rig, self.plan, self.writer
        st = self._valve_state()
        cal_r = self._calibrator_reading()
        cal = cal_r.pressure_kPa if cal_r is not None else None
        f_r = self._force_reading()
        force = f_r[1] if f_r is not None else None
        now = time.monotonic()
        mon = st.monitor_kPa if st else None
        self.hist.append(
            Sample(
                now,
                monitor=mon,
                calibrator=cal,
                force=force,
                monitor_id=_valve_reading_id(st),
                calibrator_id=cal_r.t if cal_r is not None else None,
                force_id=f_r[0] if f_r is not None else None,
            )
        )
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
            host_age=self._host_age,
        )
        if not self.commanding:
            return  # vented on purpose: watch, do not command
        cal_age = rig.calibrator.age_s() if rig.calibrator is not None else None
        # a stall is not time the loop saw the error: dt capped at two sample periods
        cmd = self.outer.command(self.setpoint_kPa, cal, cal_age, dt, 2.0 / plan.sample_hz)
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
        gap = self._loop_gap
        if gap and time.monotonic() - gap[2] > CAUSE_WINDOW_S:
            gap = None
        # both seen: a stop of the whole host is also a gap of its loop (the two measure the
        # same seconds, within a fraction); a loop held up much longer than a short stall of
        # the host (a loaded machine) is what outlasted the lease
        if gap and not (stall and stall.gap_s >= gap[1] - STALL_EXPLAINS_S):
            return f"the run loop was held up {gap[1]:.1f} s at t={gap[0]:.1f} s"
        if stall:
            return stall.describe()
        silence = getattr(self._link(), "longest_tx_silence", None)
        if silence is not None and "host-watchdog" in (faults or ()):
            s = silence(CAUSE_WINDOW_S)
            wd_s = (getattr(self._link(), "identify", {}) or {}).get("watchdog_ms", 500) / 1000
            if s >= wd_s:
                return f"the link wrote nothing for {num(s)} s (the link process did not run)"
            return (
                f"no host stall: the host wrote at least every {num(s)} s; the line or the "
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
        """Tick for `seconds` of time the host ran (or until `until()` is true); True if
        `until` ended it. A stall of the host (stopped, starved) does not eat the wait."""
        period = 1.0 / self.plan.sample_hz
        clock = self.stall_watch.host_time
        end = clock() + seconds
        last = time.monotonic()
        while True:
            now = time.monotonic()
            self.stall_watch.poke()  # the stall-watch thread pokes too; either sees a gap
            self._renew_link_lease()
            prev = self._last_loop_t  # across waits: a step's own work too
            if prev is not None and now - prev > LEASE_S:
                self._loop_gap = (self.writer.elapsed_s() - (now - prev), now - prev, now)
            self._last_loop_t = now
            self.tick(now - last)
            last = now
            if until is not None and until():
                return True
            h = clock()
            if h >= end:
                return False
            time.sleep(max(0.0, min(period - (time.monotonic() - now), end - h)))

    def _window(self, seconds: float, column: str) -> list[float]:
        """Distinct readings of column ("monitor", "calibrator", "force") of the last
        `seconds` of samples."""
        return self.hist.window(seconds, column)

    def _run_time(self, t_monotonic: float) -> float:
        """A host monotonic time as run time (the writer's t_s)."""
        return self.writer.elapsed_s() - (time.monotonic() - t_monotonic)

    # -- frames and angle ---------------------------------------------------------------------
    def _on_shot(self, shot) -> None:
        if shot.ok is False:
            err = (shot.info or {}).get("error")
            self.event("WARNING", f"step {self.step.index}: angle not measured ({err})")
        if shot.dropped:
            self.event(
                "INFO",
                f"step {self.step.index}: {shot.dropped} queued frame(s) from before the step "
                "settled dropped",
            )

    def _take_frames(self, t_settled: float) -> tuple[dict, bool]:
        """The step's frame and angle, all exposed at or after t_settled: (row cells, stable).
        stable: the angle settled (two frames of distinct exposures agree), or no angle."""
        plan, s = self.plan, self.plan.settle
        cells = {"angle_deg": None, "angle_ok": None, "frame": None, "frame_exposed_s": None}
        if self.frames is None or not (plan.frames or plan.angle):
            return cells, True
        shot = self.frames.shot(not_before=t_settled)
        stable = True
        if self.frames.angle_fn is not None:
            shot, stable = self.frames.settled_angle(shot, s.angle_change_deg, s.max_wait_s)
        exposed_s = self._run_time(shot.t_exposed)
        cells.update(angle_deg=shot.angle, angle_ok=shot.ok, frame_exposed_s=round(exposed_s, 3))
        if plan.frames:
            cells["frame"] = save_frame(self.writer, self.step.index, shot, exposed_s)
        return cells, stable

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
        s = plan.settle
        clock = self.stall_watch.host_time
        t_step = clock()
        rule = self.kind.settle_rule

        # the valve monitor (+/-9 kPa) stands in only where the rig has no calibrator
        fallback = self.rig.calibrator is None

        def pressure_ok() -> bool:
            return pressure_settled(
                self.hist,
                clock(),
                t_step,
                sp,
                s,
                plan.dwell_s,
                reachable=reachable,
                rule=rule,
                monitor_fallback=fallback,
            )

        settled = self.wait(s.max_wait_s, until=pressure_ok)
        t_settled = time.monotonic()
        if reachable and not settled:
            vals, _ = self.hist.pressure_window(s.window_s, monitor_fallback=fallback)
            n_window = len(vals)
            if not vals:  # a slow calibrator: its last reading the safety rules still accept
                vals, _ = self.hist.pressure_window(
                    max(s.window_s, plan.stale_s), monitor_fallback=fallback
                )
                vals = vals[-1:]
            why = tracking_failure(vals, sp, prev_kPa, s)
            if why:
                # a firmware that vented (its watchdog after a long host stop) explains a
                # chamber that is not at the setpoint: its fault is the reason, not tracking
                raise Abort(self._firmware_fault_now() or why)
            got = statistics.fmean(vals)
            few = (
                f"; {n_window} distinct reading(s) in the {s.window_s:g} s window, "
                f"{MIN_READINGS} needed"
                if n_window < MIN_READINGS
                else ""
            )
            self.event(
                "WARNING",
                f"step {step.index}: not settled at {sp:g} kPa (chamber {num(got)} kPa{few})",
            )
        if not reachable:
            settled = False
            self.event(
                "INFO",
                f"step {step.index}: {sp:g} kPa is below the valve's "
                f"{self.valve_min_kPa:g} kPa minimum; dwell only",
            )
        cells, stable = self._take_frames(t_settled)
        settled = settled and stable
        if cells["angle_deg"] is not None:
            self._last_angle = cells["angle_deg"]
        cal_vals = self._window(s.window_s, "calibrator")
        mon_vals = self._window(s.window_s, "monitor")
        f_vals = self._window(s.window_s, "force")
        row = {
            "step": step.index,
            "cycle": step.cycle,
            "direction": step.direction,
            "phase": step.phase,
            "setpoint_kPa": sp,
            "valve_monitor_kPa": statistics.fmean(mon_vals) if mon_vals else None,
            "calibrator_kPa": statistics.fmean(cal_vals) if cal_vals else None,
            "calibrator_std_kPa": statistics.pstdev(cal_vals) if len(cal_vals) > 1 else None,
            "calibrator_n": len(cal_vals) if self.rig.calibrator is not None else None,
            "angle_deg": cells["angle_deg"],
            "angle_ok": cells["angle_ok"],
            "force_N": statistics.fmean(f_vals) if f_vals else None,
            "settled": bool(settled),
            "t_start_s": round(t_start, 3),
            "t_end_s": round(self.writer.elapsed_s(), 3),
            "frame": cells["frame"],
            "frame_exposed_s": cells["frame_exposed_s"],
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
        if rig.camera is not None:
            self.frames = FrameTaker(
                rig.camera,
                rig.angle_fn if plan.angle else None,
                wait=self.wait,
                timeout_s=self.frame_timeout_s,
                on_shot=self._on_shot,
                clock=lambda: self.stall_watch.host_time(),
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
                row = self.run_step(step, prev)
                prev = step.setpoint_kPa
                if self._bar:
                    self._bar.update(1)
                if self.kind.after_step is not None and self.kind.after_step(self, step, row):
                    break  # the kind has what it needs (a precondition that converged)
            if self.kind.finish is not None:
                self.kind.finish(self)  # the kind's own last step (the valve calibration's fit)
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
            # from here to the manifest a second Ctrl-C (or a live abort) is held, not raised
            with self._held:
                self.shutting_down = True
                if self._bar:
                    self._guard(self._bar.close)
                    self._bar = None
                status, reason = self.shutdown(status, reason)
                self._guard(self.stall_watch.stop)
                renew = getattr(self._link(), "renew_lease", None)
                if renew is not None:
                    self._guard(renew, None)  # between runs the link heartbeats by itself again
                if cal is not None and hasattr(cal, "on_bad_line"):
                    cal.on_bad_line = old_hook
        if interrupted or self._held.count:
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
        if self.kind.summary is not None:
            out.update(self.kind.summary(self))  # the kind's own verdict (precondition)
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


def run_plan(rig, plan: Plan, out_dir, **kw) -> RunResult:
    return Runner(rig, plan, out_dir, **kw).run()
