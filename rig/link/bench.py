"""`softbend bench link`: the serial link to the firmware, measured (not a timed test).

Runs the real firmware in simavr paced to the wall clock (or the emulator), streams
telemetry at --hz while sending heartbeats at --rtt-hz, and reports telemetry rate, loss,
corruption, request round-trip times and how much of the line's byte rate is used.
With --watchdog it also measures how long after the last host frame the firmware vents:
[ms after the heartbeat's reply arrived, ms after it was sent] (a lower and an upper
bound on the time since the device received it), the vent stamped by the back end.
"""

from __future__ import annotations

import statistics
import time

from rig.errors import BadInput


def add_arguments(parser) -> None:
    parser.add_argument("--seconds", type=float, default=5.0, help="measurement time (s)")
    parser.add_argument(
        "--backend",
        choices=("auto", "simavr", "emulator"),
        default="auto",
        help="simulated firmware (default auto: simavr if installed, else the emulator)",
    )
    parser.add_argument("--port", default=None, help="a real device's port instead")
    parser.add_argument("--baud", type=int, default=115200, help="line rate (baud)")
    parser.add_argument("--hz", type=int, default=200, help="telemetry rate asked for (Hz)")
    parser.add_argument("--rtt-hz", type=float, default=50.0, help="heartbeat requests per s")
    parser.add_argument(
        "--watchdog", action="store_true", help="also measure the host-silence watchdog"
    )


def _percentile(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    k = min(len(s) - 1, max(0, int(round(q / 100 * (len(s) - 1)))))
    return s[k]


def _cpu_times() -> list[int] | None:
    """The aggregate `cpu` line of /proc/stat (Linux), or None."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None


def _load_context(before: list[int] | None) -> dict:
    """How busy the machine was during the benchmark (its numbers depend on it)."""
    import os

    out = {"load_average_1min": round(os.getloadavg()[0], 2)}
    after = _cpu_times()
    if before and after and len(after) > 7:
        d = [b - a for a, b in zip(before, after)]
        total = sum(d[:8]) or 1
        out["cpu_idle_fraction"] = round((d[3] + d[4]) / total, 3)
        out["cpu_steal_fraction"] = round(d[7] / total, 3)  # a VM's host taking the CPU
    return out


def run(args) -> dict:
    from rig.link.backend import resolve_kind, start_backend
    from rig.link.link import ValveLink

    if args.seconds <= 0 or not 0 <= args.hz <= 500 or args.rtt_hz <= 0:
        raise BadInput("need --seconds > 0, 0 <= --hz <= 500 and --rtt-hz > 0")
    backend = None
    result: dict = {}
    cpu0 = _cpu_times()
    if args.port:
        port, kind = args.port, "device"
    else:
        # the emulator in a process of its own (as the runs have it): inside this one, the
        # load on the measuring process would stop the board too. simavr on its pty, the
        # line firmware/README.md's numbers were measured on
        emulator = resolve_kind(args.backend) == "emulator"
        backend = start_backend(args.backend, line="tcp" if emulator else "pty")
        port, kind = backend.port, backend.kind
    try:
        with ValveLink(port, args.baud, heartbeat_s=None) as link:
            result.update(_measure(link, args, kind))
            if args.watchdog and backend is not None:
                result.update(_measure_watchdog(link, backend))
    finally:
        if backend is not None:
            if kind == "simavr" and result:
                result["sim_slip_s"] = round(backend.sim_time()["slip_s"], 4)
            backend.stop()
    if result:
        result.update(_load_context(cpu0))
    return result


def _measure(link, args, kind: str) -> dict:
    frames = []
    link.add_telemetry_listener(frames.append)
    link.set_stream_hz(args.hz)
    time.sleep(0.2)  # settle
    base = dict(link.stats)
    st0 = link.status()
    frames.clear()
    rtts = []
    t0 = time.monotonic()
    period = 1.0 / args.rtt_hz
    next_t = t0
    while time.monotonic() - t0 < args.seconds:
        t = time.perf_counter()
        link.heartbeat()
        rtts.append((time.perf_counter() - t) * 1000)
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    duration = time.monotonic() - t0
    stats = dict(link.stats)
    link.set_stream_hz(0)
    link.remove_telemetry_listener(frames.append)
    st1 = link.status()  # after the stream stopped: every dropped slot is inside the window
    rx = stats["bytes_rx"] - base["bytes_rx"]
    tx = stats["bytes_tx"] - base["bytes_tx"]
    byte_rate = args.baud / 10.0  # 8N1: 10 bits per byte
    seqs = [f.seq for f in frames]
    lost_gaps = sum(((b - a - 1) & 0xFFFF) for a, b in zip(seqs, seqs[1:]))
    dropped = st1["errors"]["telemetry_dropped"] - st0["errors"]["telemetry_dropped"]
    return {
        "backend": kind,
        "baud": args.baud,
        "duration_s": round(duration, 3),
        "telemetry_hz_requested": args.hz,
        "telemetry_hz": round(len(frames) / duration, 1),
        "telemetry_hz_mcu": round(
            (len(frames) - 1) * 1000 / max(1, frames[-1].t_mcu_ms - frames[0].t_mcu_ms), 1
        )
        if len(frames) > 1
        else 0.0,
        "telemetry_frames": len(frames),
        "frames_lost": lost_gaps,
        "frames_dropped_by_device": dropped,
        "frames_corrupt": stats["frames_corrupt"] - base["frames_corrupt"],
        "requests": len(rtts),
        "request_retries": stats["retries"] - base["retries"],
        "rtt_median_ms": round(statistics.median(rtts), 3) if rtts else None,
        "rtt_p99_ms": round(_percentile(rtts, 99), 3),
        "rtt_max_ms": round(max(rtts), 3) if rtts else None,
        "line_utilization": round(rx / duration / byte_rate, 4),
        "line_utilization_host_to_device": round(tx / duration / byte_rate, 4),
        "device_errors": {k: st1["errors"][k] - st0["errors"][k] for k in st1["errors"]},
    }


def _measure_watchdog(link, backend) -> dict:
    """Vent delay after the last host frame: wall clock [from the reply, from the send],
    the simulation's slip in that window, and MCU time (from 500 Hz telemetry)."""
    out = {}
    for timeout_ms in (500, 100):
        frames = []
        link.set_watchdog_ms(timeout_ms)
        link.add_telemetry_listener(frames.append)
        link.set_stream_hz(250)
        link.arm()
        link.set_counts(50)
        deadline = time.monotonic() + 1
        while backend.pwm_duty() == 0 and time.monotonic() < deadline:
            time.sleep(0.001)
        slip0 = backend.sim_time()["slip_s"] if hasattr(backend, "sim_time") else 0.0
        t_sent = time.monotonic()
        t_hb = link.heartbeat()
        t_reply = time.monotonic()
        while backend.pwm_duty() > 0 and time.monotonic() - t_sent < 3 * timeout_ms / 1000 + 1:
            time.sleep(0.001)
        t_off = backend.pwm_changed_at()  # stamped by the back end, to 0.1-0.5 ms
        slip1 = backend.sim_time()["slip_s"] if hasattr(backend, "sim_time") else 0.0
        deadline = time.monotonic() + 0.5
        while not any(f.state == "FAULT" for f in frames) and time.monotonic() < deadline:
            time.sleep(0.005)
        link.set_stream_hz(0)
        link.remove_telemetry_listener(frames.append)
        fault = next((f for f in frames if f.state == "FAULT"), None)
        key = f"watchdog_{timeout_ms}ms"
        out[f"{key}_vent_after_ms"] = [
            round((t_off - t_reply) * 1000, 1),
            round((t_off - t_sent) * 1000, 1),
        ]
        out[f"{key}_sim_slip_ms"] = round((slip1 - slip0) * 1000, 1)
        out[f"{key}_vent_after_mcu_ms"] = (fault.t_mcu_ms - t_hb) if fault else None
        link.clear_fault()
    link.set_watchdog_ms(500)
    return out
