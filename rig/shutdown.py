"""The end of every run, whatever ended it: vent, watch the chamber empty, disarm, write
the final manifest (rig.runner.Runner takes these from RunShutdown).

Every call here is guarded (`_guard`): an error is logged and a KeyboardInterrupt (a second
Ctrl-C, a live page's abort) is counted, never raised, until the manifest is written; the
first reason is kept. The vent is judged by what was seen (rig.safety.VentWatch): a run that
would be complete but whose vent was not seen to work is aborted with that reason.
"""

from __future__ import annotations

import signal
import threading
import time

from rig.safety import VentWatch, num

VENT_LOG_MIN_S = 0.5  # after the vent request the samples go on at least this long


class _HoldSigint:
    """While the run shuts down: SIGINT is counted, not raised (main thread only)."""

    def __init__(self):
        self.count = 0
        self._old = None
        self._installed = False

    def _handler(self, signum, frame):
        self.count += 1

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            old = signal.getsignal(signal.SIGINT)
            if old is not signal.SIG_IGN:
                self._old = old
                signal.signal(signal.SIGINT, self._handler)
                self._installed = True
        return self

    def __exit__(self, *exc):
        if self._installed:
            old = self._old if self._old is not None else signal.default_int_handler
            signal.signal(signal.SIGINT, old)
            self._installed = False
        return False


class RunShutdown:
    """The Runner's shutdown sequence (a mixin: it uses the Runner's rig, plan, writer,
    tick, event, summary and the link accessors)."""

    def _guard(self, fn, *args) -> bool:
        """Call fn during shutdown: an error is logged, a KeyboardInterrupt held (counted)."""
        try:
            fn(*args)
            return True
        except KeyboardInterrupt:
            self._held.count += 1
        except Exception:
            pass
        return False

    def _request_vent(self) -> tuple[bool, str | None]:
        """The host's VENT request, once more if interrupted: (acknowledged, error)."""
        err = None
        for _ in range(2):
            try:
                self.rig.valve.vent()
                return True, None
            except KeyboardInterrupt:
                self._held.count += 1
                err = "interrupted"
            except Exception as exc:
                err = f"{type(exc).__name__}: {exc}"
                break
        self._guard(
            self.event,
            "ERROR",
            f"host vent failed ({err}); the firmware vents on its own when the host falls "
            "silent (watchdog) or loses power",
        )
        return False, err

    def _watch_vent(self, vw: VentWatch) -> None:
        """Log while the chamber empties, never re-commanding, until the calibrator (the
        valve monitor where there is none) shows it empty or the watch's time is up."""
        period = 1.0 / self.plan.sample_hz
        while True:
            self._guard(self.tick, 0.0, False)
            r = self._calibrator_reading()
            cal = r.pressure_kPa if r is not None and r.t >= vw.t0 else None
            st = self._valve_state()
            mon = st.monitor_kPa if st is not None and st.t >= vw.t0 else None
            vw.see(cal, mon)
            if vw.done() and time.monotonic() - vw.t0 >= VENT_LOG_MIN_S:
                return
            try:
                time.sleep(period)
            except KeyboardInterrupt:
                self._held.count += 1

    def shutdown(self, status: str, reason: str | None) -> tuple[str, str | None]:
        """Vent, watch the chamber empty, disarm, write the manifest: (status, reason).

        A run that would be complete but whose vent was not seen to work is aborted with
        that reason; an aborted run keeps its first reason (the vent's line is an event)."""
        w = self.writer
        self.shutting_down = True
        self.setpoint_kPa = 0.0
        self.commanding = False
        self.step = None
        if status == "aborted":
            self._guard(self.event, "ERROR", f"ending the run: {reason}")
        acked, err = self._request_vent()
        vw = VentWatch(has_calibrator=self.rig.calibrator is not None, requested=acked)
        vw.request_error = err
        self._watch_vent(vw)
        vent_now = getattr(self._link(), "vent_now", None)
        if not vw.confirmed and vent_now is not None:
            self._guard(vent_now)  # in doubt: the real-time vent byte as well
        self.vented = vw.confirmed
        self.vent_record = vw.record()
        direct = getattr(self._link(), "direct_vent", None)
        if isinstance(direct, dict):
            # the link died and the host vented through the port itself (rig/link/emergency.py):
            # what the board showed then (vented, reset and booted, or nothing) is the record
            self.vent_record["direct"] = direct
            self._guard(
                self.event,
                "WARNING",
                f"direct vent through the port: {direct.get('outcome')} "
                f"({direct.get('detail')}) after {num(direct.get('seconds'), '.2f')} s",
            )
        why = vw.reason()
        if why:
            self._guard(self.event, "ERROR", why)
            if status == "complete":
                status, reason = "aborted", why
        else:
            self._guard(
                self.event,
                "INFO",
                f"vent confirmed: {vw.source} {num(vw.last_kPa)} kPa "
                f"after {num(vw.after_s, '.2f')} s",
            )

        def disarm():
            self.rig.valve.disarm()
            time.sleep(0.1)  # let the telemetry show the disarmed state in the last sample
            self.tick(0.0, safety=False)

        self._guard(disarm)
        for _ in range(2):  # the manifest is written even if a KeyboardInterrupt got through
            ok = self._guard(
                lambda: w.update(
                    vented=self.vented,
                    vent=self.vent_record,
                    summary=self.summary(),
                    final=self._final_state(),
                )
            )
            if ok:
                break
        for _ in range(2):
            if self._guard(w.finish, status, reason):
                break
        return status, reason

    def vent_and_disarm(self) -> None:
        """Inside the run (a kind's finish step): vent, wait for the chamber, disarm."""
        self.setpoint_kPa = 0.0
        self.commanding = False
        self.rig.valve.vent()
        self.wait(0.5, until=lambda: (self._calibrator_kPa() or 0.0) < 0.5)
        self.rig.valve.disarm()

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
