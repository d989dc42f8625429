"""`softbend bench sim`: how fast and how big the simulator is.

Measures one design's full path (the paper's prototype, n = 8, 0-30 kPa in 5 kPa reports)
in this process (a repeat too if it is short) and in a fresh process with one BLAS thread
(the "one core" figure), its DOFs, Newton iterations, CPU time (CPU/wall above 1
means more than one core was busy; well below 1, that the machine was shared), the process'
peak RSS (and with --heap the peak Python heap of another run, tracemalloc); then, unless
--quick, the whole Figure 6 sweep (7 x 17 = 119 designs, 5/15/30 kPa) with --workers
processes, with its CPU time (workers and this process; per design; and divided by the
workers, the wall time on that many idle cores) and the load average before and after, for
a shared machine's wall time says more about the neighbours than about the sweep.
Goals of the issue: path <= 2 s on one core, sweep <= 40 s with 2 workers (issue 23; it
was 2 min), peak memory <= 1 GB. The goals are reported, never asserted.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time
import tracemalloc

GOAL_PATH_S = 2.0
GOAL_SWEEP_S = 40.0  # issue 23 (speed): the Figure 6 sweep on 2 workers
GOAL_PEAK_MB = 1024.0
PATH_PRESSURES_KPA = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="only one design's path, no sweep")
    parser.add_argument(
        "--workers", type=int, default=2, metavar="N", help="worker processes of the sweep (2)"
    )
    parser.add_argument(
        "--out", default=None, metavar="DIR", help="keep the sweep's files here (default: temp)"
    )
    parser.add_argument(
        "--profile", action="store_true", help="add the top functions of one path (cProfile)"
    )
    parser.add_argument(
        "--no-warm-start",
        action="store_true",
        help="solve every design of the sweep from 0 kPa (no warm start from its neighbour)",
    )
    parser.add_argument(
        "--heap", action="store_true", help="add the peak Python heap of one path (tracemalloc)"
    )


class _TimedLU:
    """An LU whose solves are timed (the rest passes through)."""

    def __init__(self, lu, clock: dict) -> None:
        self._lu, self._clock = lu, clock

    def solve(self, b):
        t0 = time.process_time()
        try:
            return self._lu.solve(b)
        finally:
            self._clock["solve_s"] += time.process_time() - t0
            self._clock["solves"] += 1

    def __getattr__(self, name):
        return getattr(self._lu, name)


class linear_algebra_clock:
    """Within it, the CPU seconds of every sparse factorisation and triangular solve of the
    simulator (simulator.solver.factorize, patched): the path's linear-algebra floor, the
    time no faster assembly or fewer Python steps can go below with the same Newton
    iterations and the same LU."""

    def __enter__(self) -> dict:
        from simulator import solver

        self._solver, self._orig = solver, solver.factorize
        self.clock = {"factorize_s": 0.0, "factorizations": 0, "solve_s": 0.0, "solves": 0}
        clock, orig = self.clock, self._orig

        def timed(*a, **kw):
            t0 = time.process_time()
            lu = orig(*a, **kw)
            clock["factorize_s"] += time.process_time() - t0
            clock["factorizations"] += 1
            return _TimedLU(lu, clock)

        solver.factorize = timed
        return clock

    def __exit__(self, *exc) -> None:
        self._solver.factorize = self._orig


def _rss_MB(who=resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0  # kB on Linux


def _timed(solve, params, pressures):
    t0, c0 = time.perf_counter(), time.process_time()
    res = solve(params, pressures)
    return res, time.perf_counter() - t0, time.process_time() - c0


def bench_path(solve=None, params=None, profile=False, heap=False) -> dict:
    from simulator.sweep import real_solve

    solve = solve or real_solve
    params = dict(params or {"n": 8})
    rss_before = _rss_MB()
    res, wall1, cpu1 = _timed(solve, params, PATH_PRESSURES_KPA)
    rss_path = _rss_MB()
    wall2 = cpu2 = None
    if wall1 < 10.0:  # a repeat tells first-call costs from the path itself; skip if slow
        _, wall2, cpu2 = _timed(solve, params, PATH_PRESSURES_KPA)
    heap_peak = None
    if heap:
        tracemalloc.start()
        solve(params, PATH_PRESSURES_KPA)
        heap_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    floor = None
    if solve is real_solve:
        with linear_algebra_clock() as clock:
            _, wall3, cpu3 = _timed(solve, params, PATH_PRESSURES_KPA)
        floor = clock["factorize_s"] + clock["solve_s"]
    pts = list(getattr(res, "points", []) or [])
    out = {
        "path_design": params,
        "path_pressures_kPa": PATH_PRESSURES_KPA,
        "path_wall_s": round(wall1, 3),
        "path_wall_s_repeat": round(wall2, 3) if wall2 is not None else None,
        "path_cpu_s": round(cpu1, 3),
        "path_cpu_over_wall": round(cpu1 / wall1, 2) if wall1 > 0 else None,
        "path_cpu_s_repeat": round(cpu2, 3) if cpu2 is not None else None,
        "path_solver_wall_s": getattr(res, "wall_s", None),
        "dofs": getattr(res, "dofs", None),
        "newton_iterations": getattr(res, "newton_iterations", None),
        "path_converged": bool(getattr(res, "converged", False)),
        "path_last_converged_kPa": getattr(res, "last_converged_kPa", None),
        "path_reason": getattr(res, "reason", None),
        "path_angle_deg_at_30kPa": next(
            (round(p.angle_deg, 3) for p in pts if abs(p.pressure_kPa - 30.0) < 1e-9), None
        ),
        # CPU seconds of the LU factorisations and solves of one more run of the path, and
        # their share of its CPU time: what the path costs with nothing but linear algebra
        "path_linear_algebra_floor_s": round(floor, 3) if floor is not None else None,
        "path_linear_algebra_share": round(floor / cpu3, 3) if floor is not None else None,
        "path_linear_algebra_detail": clock if floor is not None else None,
        "path_heap_peak_MB": round(heap_peak / 2**20, 1) if heap_peak is not None else None,
        "rss_before_path_MB": round(rss_before, 1),
        "process_peak_rss_MB": round(rss_path, 1),
    }
    if profile:
        out["path_profile_top"] = _profile(solve, params)
    return out


_ONE_THREAD_SCRIPT = """
import json, sys, time
from simulator import Design, solve_path
params, pressures = json.loads(sys.argv[1]), json.loads(sys.argv[2])
from simulator.bench import linear_algebra_clock
solve_path(Design(**params), [0.0, 1.0])  # first-call costs (imports, caches) out of the way
t0, c0 = time.perf_counter(), time.process_time()
res = solve_path(Design(**params), pressures)
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
with linear_algebra_clock() as clock:
    solve_path(Design(**params), pressures)
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "converged": res.converged,
                  "floor_s": clock["factorize_s"] + clock["solve_s"]}))
"""


def bench_path_one_thread(params=None) -> dict:
    """The real path in a fresh process with one BLAS thread: the "one core" number."""
    import json
    import subprocess

    from simulator.sweep import THREAD_VARS

    env = dict(os.environ, **{k: "1" for k in THREAD_VARS})
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            _ONE_THREAD_SCRIPT,
            json.dumps(dict(params or {"n": 8})),
            json.dumps(PATH_PRESSURES_KPA),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    if proc.returncode != 0:
        return {"path_one_thread_error": proc.stderr.strip().splitlines()[-1:]}
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    return {
        "path_one_thread_wall_s": round(doc["wall_s"], 3),
        "path_one_thread_cpu_s": round(doc["cpu_s"], 3),
        "path_one_thread_linear_algebra_floor_s": round(doc["floor_s"], 3),
    }


def _profile(solve, params, top=10) -> list[dict]:
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    solve(params, PATH_PRESSURES_KPA)
    prof.disable()
    stats = pstats.Stats(prof)
    total = sum(v[2] for v in stats.stats.values()) or 1.0
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:top]
    return [
        {
            "function": f"{os.path.basename(file)}:{line}:{name}",
            "tottime_s": round(v[2], 3),
            "share": round(v[2] / total, 3),
            "calls": v[1],
        }
        for (file, line, name), v in rows
    ]


def bench_sweep(workers=2, out_dir=None, solve=None, warm_start=True) -> dict:
    from simulator.sweep import (
        FIG6_E_MPA,
        FIG6_N,
        FIG6_PRESSURES_KPA,
        grid_params,
        read_rows,
        run_sweep,
    )

    load_before = os.getloadavg()
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu0 = time.process_time()
    with tempfile.TemporaryDirectory(prefix="softbend-bench-") as tmp:
        out = out_dir or tmp
        s = run_sweep(
            grid_params(FIG6_N, FIG6_E_MPA),
            FIG6_PRESSURES_KPA,
            out,
            workers=workers,
            solve=solve,
            fresh=True,
            progress=sys.stderr.isatty(),
            warm_start=warm_start,
        )
        rows = read_rows(s.csv_path)
        walls = sorted({(r["n"], r["E_MPa"]): float(r["wall_s"]) for r in rows}.values())
        its = {(r["n"], r["E_MPa"]): int(r["newton_iterations"] or 0) for r in rows}
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    # the workers' CPU (children, reaped when the pool closes) and this process' own
    worker_cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    cpu = worker_cpu + (time.process_time() - cpu0)
    n_run = max(s.designs_run, 1)
    by_p = {e["pressure_kPa"]: e for e in s.optimum["pressures"]}
    return {
        "sweep_designs": s.designs_total,
        "sweep_workers": workers,
        "sweep_wall_s": round(s.wall_s, 2),
        # CPU seconds: what the sweep costs whatever else runs on the machine; divided by
        # the workers it is the wall time the sweep would take on that many idle cores
        "sweep_cpu_s": round(cpu, 1),
        "sweep_cpu_s_per_design": round(cpu / n_run, 3),
        "sweep_wall_s_if_idle": round(cpu / max(workers, 1), 1),
        "sweep_newton_iterations": sum(its.values()),
        # designs solved from their neighbour in E (sweep.py's warm start) and by the full
        # continuation from 0 kPa (a chain's first design, or a warm start refused)
        "sweep_warm_start": bool(warm_start and solve is None),
        "sweep_designs_warm": sum(v == "warm" for v in s.starts.values()),
        "sweep_designs_path": sum(v == "path" for v in s.starts.values()),
        "sweep_path_designs": sorted(k for k, v in s.starts.items() if v == "path"),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "sweep_design_wall_s_median": round(walls[len(walls) // 2], 3) if walls else None,
        "sweep_design_wall_s_max": round(walls[-1], 3) if walls else None,
        "sweep_worker_peak_rss_MB": round(_rss_MB(resource.RUSAGE_CHILDREN), 1),
        "sweep_reached": {f"{p:g}kPa": e["designs_reached"] for p, e in by_p.items()},
        "sweep_optimum": {
            f"{p:g}kPa": (
                {k: e["model"][k] for k in ("n", "E_MPa", "E_over_mu", "angle_deg")}
                if e["model"]
                else None
            )
            for p, e in by_p.items()
        },
        "sweep_out": str(out_dir) if out_dir else None,
    }


def run(args) -> dict:
    result = {
        "benchmark": "sim",
        "cpu_count": os.cpu_count(),
        "load_average_start": [round(v, 2) for v in os.getloadavg()],
    }
    result.update(
        bench_path(profile=getattr(args, "profile", False), heap=getattr(args, "heap", False))
    )
    result.update(bench_path_one_thread())
    if not getattr(args, "quick", False):
        result.update(
            bench_sweep(
                workers=getattr(args, "workers", 2),
                out_dir=args.out,
                warm_start=not getattr(args, "no_warm_start", False),
            )
        )
    peak = max(result["process_peak_rss_MB"], result.get("sweep_worker_peak_rss_MB") or 0.0)
    result["peak_memory_MB"] = peak
    result["goals"] = {
        "path_s": {
            "goal": GOAL_PATH_S,
            "reached": min(
                result["path_wall_s"],
                result["path_wall_s_repeat"] or math.inf,
                result.get("path_one_thread_wall_s") or math.inf,
            )
            <= GOAL_PATH_S,
        },
        "peak_MB": {"goal": GOAL_PEAK_MB, "reached": peak <= GOAL_PEAK_MB},
    }
    if "sweep_wall_s" in result:
        result["goals"]["sweep_s"] = {
            "goal": GOAL_SWEEP_S,
            "reached": result["sweep_wall_s"] <= GOAL_SWEEP_S,
            "reached_if_idle": result["sweep_wall_s_if_idle"] <= GOAL_SWEEP_S,
        }
    return result
