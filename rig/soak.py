"""`softbend bench soak`: the demo's ramp, run again and again beside CPU-bound processes.

    softbend bench soak --load 4 --runs 20 [--backend auto] [--json]

Starts --load processes that only spin (`while True: pass`, one Python each, as a busy
lab PC's camera software or analysis would compete), then runs the demo's ramp (0 -> 25
-> 0 kPa in 2.5 kPa steps, a frame and a vision angle per step, the demo's timing) --runs
times on a fresh virtual rig each, and prints how many completed, the abort reasons, the
host stalls seen (rig.host_health) and the machine's load. The spinning processes are
ended (by their pid) whatever happens. Run folders go to --out (default: a temporary
folder, removed unless --keep).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections import Counter

from rig.errors import BadInput


def add_arguments(parser) -> None:
    parser.add_argument("--load", type=int, default=4, help="CPU-bound processes beside it")
    parser.add_argument("--runs", type=int, default=20, help="ramps to run")
    parser.add_argument(
        "--backend",
        choices=("auto", "simavr", "emulator", "twin"),
        default="auto",
        help="firmware of the virtual rig (default auto: simavr if installed)",
    )
    parser.add_argument("--peak", type=float, default=25.0, help="ramp peak (kPa)")
    parser.add_argument("--step", type=float, default=2.5, help="ramp step (kPa)")
    parser.add_argument("--out", default=None, help="keep the run folders here")


def start_load(n: int) -> list[subprocess.Popen]:
    spin = "while True: pass"
    return [
        subprocess.Popen([sys.executable, "-c", spin], stdin=subprocess.DEVNULL) for _ in range(n)
    ]


def stop_load(procs) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _link_stats(rig) -> dict:
    """What the link measured of itself: its longest silence, write and late wake-up."""
    link = getattr(rig, "link", None)
    stats = dict(getattr(link, "stats", None) or {})
    keys = ("tx_gap_max_s", "tx_wait_max_s", "hb_late_max_s", "heartbeats_sent")
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in stats.items() if k in keys}


def reason_class(reason: str | None) -> str:
    """A reason without its numbers, to count alike aborts together."""
    if not reason:
        return "complete"
    return re.sub(r"-?\d+(\.\d+)?", "N", reason.split(" (")[0])[:80]


def run(args) -> dict:
    import tempfile
    from pathlib import Path

    from rig.commands.demo import DEMO_SETTINGS
    from rig.plans import Plan
    from rig.prediction import predict
    from rig.runner import run_plan
    from rig.virtual import VirtualRig

    if args.load < 0 or args.runs < 1:
        raise BadInput("bench soak: --load must be >= 0 and --runs >= 1")
    plan = (
        Plan.defaults("ramp")
        .apply({**DEMO_SETTINGS, "peak_kPa": args.peak, "step_kPa": args.step})
        .validate()
    )
    tmp = None
    if args.out:
        out = Path(args.out)
    else:
        tmp = tempfile.TemporaryDirectory(prefix="softbend-soak-")
        out = Path(tmp.name)
    pred = predict(None)  # solved once and cached, as the demo does; before the load starts
    load_before = os.getloadavg()
    t0 = time.monotonic()
    runs = []
    procs = start_load(args.load)
    try:
        for i in range(args.runs):
            t_run = time.monotonic()
            with VirtualRig(backend=args.backend, prediction=pred, seed=i) as rig:
                backend = rig.describe()["backend"]
                priority = rig.firmware.get("link_priority", "-")
                res = run_plan(rig, plan, out, design=pred.design, progress=False)
            runs.append(
                {
                    "status": res.status,
                    "reason": res.reason,
                    "wall_s": round(time.monotonic() - t_run, 1),
                    "host_stalls": res.summary.get("host_stalls", 0),
                    "host_stall_max_s": res.summary.get("host_stall_max_s", 0.0),
                    "link_tx_gap_max_s": res.summary.get("link_tx_gap_max_s"),
                    "link": _link_stats(rig),
                    "steps_done": res.summary.get("steps_done"),
                }
            )
            print(
                f"soak: run {i + 1}/{args.runs}: {res.status}"
                + (f" ({res.reason})" if res.reason else "")
                + f", {runs[-1]['wall_s']} s, stalls {runs[-1]['host_stalls']}"
                f" (max {runs[-1]['host_stall_max_s']} s), link silent at most "
                f"{runs[-1]['link_tx_gap_max_s']} s",
                file=sys.stderr,
                flush=True,
            )
    finally:
        load_during = os.getloadavg()
        stop_load(procs)
        if tmp is not None:
            tmp.cleanup()
    done = sum(r["status"] == "complete" for r in runs)
    reasons = Counter(reason_class(r["reason"]) for r in runs if r["status"] != "complete")
    return {
        "completed": done,
        "aborted": len(runs) - done,
        "runs": len(runs),
        "load_processes": args.load,
        "abort_reasons": dict(reasons),
        "host_stalls_total": sum(r["host_stalls"] for r in runs),
        "host_stall_max_s": max((r["host_stall_max_s"] for r in runs), default=0.0),
        "run_wall_s_max": max((r["wall_s"] for r in runs), default=0.0),
        # the firmware vents after 0.5 s without a valid frame: the link's margin
        "link_tx_gap_max_s": max((r["link_tx_gap_max_s"] or 0.0 for r in runs), default=0.0),
        "backend": backend if runs else args.backend,
        "link_priority": priority if runs else None,
        "cpu_count": os.cpu_count(),
        "loadavg_1min_before": round(load_before[0], 2),
        "loadavg_1min_end": round(load_during[0], 2),
        "wall_s": round(time.monotonic() - t0, 1),
        "details": runs,
    }
