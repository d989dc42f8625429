"""Parameter sweeps over designs (the paper's Figure 6): n x E x pressures.

    from simulator.sweep import run_sweep, grid_params
    summary = run_sweep(grid_params(n_values=range(6, 13), E_values=range(4, 21)),
                        pressures_kPa=[5, 15, 30], out_dir="out", workers=2)

Each design is one task: one call of the solve function (by default `simulator.solve_path`)
over the whole pressure path. Tasks run in local worker processes (`workers`), in this
process (`workers=1`), or on an existing dask.distributed scheduler (`dask="tcp://..."` or a
`distributed.Client`). Rows are appended to `sweep.csv` and flushed as each design finishes,
so an interrupted sweep resumes from what it wrote: designs already in the CSV are skipped.
At the end the CSV is read back whole and `heatmap_<P>kPa.png` (one per pressure) and
`optimum.json` (the optimum per pressure beside the paper's) are written.

The solve function is injectable: `solve(params: dict, pressures_kPa: list[float])` returns
an object with the attributes of `simulator.PathResult` (points with pressure_kPa, angle_deg,
tip_mm, volume_mm3, max_stretch, max_beam_strain; converged, last_converged_kPa, reason,
dofs, newton_iterations, wall_s). `params` are keyword arguments of `simulator.Design`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from simulator.sweep_analysis import (  # noqa: F401  (re-exported: the sweep's public names)
    FIG6_E_MPA,
    FIG6_N,
    FIG6_PRESSURES_KPA,
    PAPER_OPTIMUM,
    _key,
    _pkey,
    grid_arrays,
    optimum_report,
    plot_heatmap,
)

COLUMNS = [
    "n",
    "E_MPa",
    "l_over_w",
    "E_over_mu",
    "pressure_kPa",
    "angle_deg",
    "converged",
    "path_converged",
    "last_converged_kPa",
    "reason",
    "max_stretch",
    "max_beam_strain",
    "tip_x_mm",
    "tip_y_mm",
    "tip_z_mm",
    "volume_mm3",
    "dofs",
    "newton_iterations",
    "wall_s",
]

SolveFn = Callable[[dict, list], Any]


class SweepError(RuntimeError):
    """A sweep that cannot run (bad grid, CSV of another sweep, every design failed)."""


# --------------------------------------------------------------------------- grid


def grid_params(
    n_values: Iterable[float], E_values: Iterable[float], base: dict | None = None
) -> list[dict]:
    """Design keyword arguments for every (n, E) pair, n outer: [{"n": 6, "E_MPa": 4.0}, ...]."""
    base = dict(base or {})
    out = []
    for n in n_values:
        if float(n) != int(n) or int(n) < 1:
            raise SweepError(f"n must be a positive whole number, got {n:g}")
        for E in E_values:
            if not float(E) > 0:
                raise SweepError(f"E must be positive, got {E:g} MPa")
            out.append({**base, "n": int(n), "E_MPa": float(E)})
    if not out:
        raise SweepError("the grid is empty")
    return out


def design_geometry(base: dict | None = None) -> dict:
    """L_mm, R_mm, m, mu_MPa of the designs (simulator.Design with the base's changes)."""
    from simulator.design import Design, DesignError

    try:
        d = Design(**(base or {}))
    except (DesignError, TypeError) as exc:
        raise SweepError(f"the sweep's base design is invalid: {exc}") from None
    return {"L_mm": d.L_mm, "R_mm": d.R_mm, "m": d.m, "mu_MPa": d.mu_MPa}


def l_over_w(n: int, geo: dict) -> float:
    """Cell aspect ratio l/w = m L / (2 n pi R) (paper eq. 7)."""
    return geo["m"] * geo["L_mm"] / (2.0 * n * math.pi * geo["R_mm"])


# --------------------------------------------------------------------------- one task


def real_solve(params: dict, pressures_kPa: list[float]):
    """The default solve function: simulator.solve_path on Design(**params)."""
    from simulator import Design, solve_path

    return solve_path(Design(**params), pressures_kPa=list(pressures_kPa))


def _get(obj, name, default=None):
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def evaluate_design(
    params: dict, pressures_kPa: Sequence[float], solve: SolveFn | None = None, geo=None
) -> list[dict]:
    """Solve one design's path and return one CSV row per requested pressure.

    A pressure the path did not reach gets converged=False and an empty angle; an exception
    of the solver becomes a row with reason "error: ..." rather than ending the sweep.
    """
    solve = solve or real_solve
    geo = geo or design_geometry()
    targets = sorted({float(p) for p in pressures_kPa})
    path = [0.0, *[p for p in targets if p > 0]]
    t0 = time.perf_counter()
    try:
        res = solve(dict(params), path)
        error = None
    except Exception as exc:  # noqa: BLE001 - one failed design must not end the sweep
        res = None
        error = f"error: {type(exc).__name__}: {exc}".replace("\n", " ")[:300]
    wall = time.perf_counter() - t0
    points = {}
    if res is not None:
        for pt in _get(res, "points", []) or []:
            points[_pkey(_get(pt, "pressure_kPa"))] = pt
    n, E = int(params["n"]), float(params["E_MPa"])
    mu = float(params.get("mu_MPa", geo["mu_MPa"]))
    common = {
        "n": n,
        "E_MPa": E,
        "l_over_w": round(l_over_w(n, {**geo, **params}), 6),
        "E_over_mu": round(E / mu, 6),
        "path_converged": bool(_get(res, "converged", False)) if res is not None else False,
        "last_converged_kPa": _get(res, "last_converged_kPa") if res is not None else None,
        "reason": error if res is None else _get(res, "reason"),
        "dofs": _get(res, "dofs") if res is not None else None,
        "newton_iterations": _get(res, "newton_iterations") if res is not None else None,
        "wall_s": round(float(_get(res, "wall_s", wall) or wall), 4) if res is not None else wall,
    }
    rows = []
    for p in targets:
        pt = points.get(_pkey(p))
        row = {**common, "pressure_kPa": p}
        if pt is not None and _finite(_get(pt, "angle_deg")):
            tip = _get(pt, "tip_mm") or (None, None, None)
            row.update(
                angle_deg=float(_get(pt, "angle_deg")),
                converged=True,
                max_stretch=_get(pt, "max_stretch"),
                max_beam_strain=_get(pt, "max_beam_strain"),
                tip_x_mm=tip[0],
                tip_y_mm=tip[1],
                tip_z_mm=tip[2],
                volume_mm3=_get(pt, "volume_mm3"),
            )
        else:
            row.update(converged=False)
        rows.append(row)
    return rows


def _finite(x) -> bool:
    try:
        return x is not None and math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


def _task(params, pressures_kPa, solve, geo):
    return evaluate_design(params, pressures_kPa, solve, geo)


def _worker_init():
    # Ctrl-C goes to the whole process group: let only the parent handle it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


# --------------------------------------------------------------------------- the CSV


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if not math.isfinite(v):
            return ""
        return repr(round(v, 6))
    return str(v)


def read_rows(csv_path: str | os.PathLike) -> list[dict]:
    """The rows of a sweep.csv as dicts of strings (a torn last line is dropped)."""
    path = Path(csv_path)
    if not path.exists():
        return []
    with path.open(newline="") as fh:
        reader = csv.DictReader(fh)
        if reader.fieldnames is None:
            return []
        if list(reader.fieldnames) != COLUMNS:
            raise SweepError(f"{path} was not written by this sweep (columns differ)")
        return [r for r in reader if None not in r.values() and len(r) == len(COLUMNS)]


def _repair_tail(path: Path) -> None:
    """Cut a last line torn by a kill, so appending continues on a line boundary."""
    if not path.exists() or path.stat().st_size == 0:
        return
    data = path.read_bytes()
    if data.endswith(b"\n"):
        return
    cut = data.rfind(b"\n") + 1
    with path.open("r+b") as fh:
        fh.truncate(cut)


class _CsvAppender:
    def __init__(self, path: Path):
        self.path = path
        _repair_tail(path)
        new = not path.exists() or path.stat().st_size == 0
        self.fh = path.open("a", newline="")
        self.writer = csv.writer(self.fh, lineterminator="\n")
        if new:
            self.writer.writerow(COLUMNS)
            self._flush()

    def write(self, rows: list[dict]) -> None:
        for row in rows:
            self.writer.writerow([_fmt(row.get(c)) for c in COLUMNS])
        self._flush()

    def _flush(self):
        self.fh.flush()
        os.fsync(self.fh.fileno())

    def close(self):
        self.fh.close()


# --------------------------------------------------------------------------- the sweep


@dataclass
class SweepSummary:
    out_dir: Path
    csv_path: Path
    optimum_path: Path
    heatmaps: list[Path]
    designs_total: int
    designs_run: int
    designs_skipped: int
    wall_s: float
    optimum: dict = field(default_factory=dict)
    designs_missing: int = 0

    def to_dict(self) -> dict:
        return {
            "out_dir": str(self.out_dir),
            "csv": str(self.csv_path),
            "optimum_json": str(self.optimum_path),
            "heatmaps": [str(p) for p in self.heatmaps],
            "designs_total": self.designs_total,
            "designs_run": self.designs_run,
            "designs_skipped": self.designs_skipped,
            "designs_missing": self.designs_missing,
            "wall_s": round(self.wall_s, 3),
            "optimum": self.optimum,
        }


def _meta_check(out: Path, base: dict, fresh: bool) -> None:
    meta_path = out / "sweep_meta.json"
    meta = {"schema_version": 1, "base_design": base}
    if meta_path.exists() and not fresh:
        try:
            old = json.loads(meta_path.read_text())
        except ValueError:
            old = None
        if old is not None and old.get("base_design") != base:
            raise SweepError(
                f"{out} holds a sweep of another base design; use another --out or --fresh"
            )
    meta_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")


def run_sweep(
    params_list: Sequence[dict],
    pressures_kPa: Sequence[float],
    out_dir: str | os.PathLike,
    *,
    workers: int | None = None,
    dask: Any = None,
    solve: SolveFn | None = None,
    progress: bool = True,
    fresh: bool = False,
    plots: bool = True,
    on_result: Callable[[dict, list[dict]], None] | None = None,
    time_budget_s: float | None = None,
) -> SweepSummary:
    """Run every design in `params_list` over `pressures_kPa`; see the module docstring.

    workers: local processes (default: the CPU count; 1 runs in this process).
    dask: a scheduler address or a distributed.Client; then `workers` is ignored.
    fresh: discard an existing sweep.csv instead of resuming from it.
    on_result(params, rows) is called in this process after each design is written.
    time_budget_s: stop after this long (running designs are ended, pending ones dropped);
    the CSV keeps what finished, the summary counts the designs left out, a rerun resumes.
    """
    t0 = time.perf_counter()
    pressures = sorted({float(p) for p in pressures_kPa})
    if not pressures:
        raise SweepError("no pressures to sweep")
    if any(p <= 0 for p in pressures):
        raise SweepError("sweep pressures must be positive (0 kPa is the start of every path)")
    if not params_list:
        raise SweepError("no designs to sweep")
    keys = [_key(p["n"], p["E_MPa"]) for p in params_list]
    if len(set(keys)) != len(keys):
        raise SweepError("the grid holds the same (n, E) twice")
    base = {k: v for k, v in params_list[0].items() if k not in ("n", "E_MPa")}
    geo = design_geometry(base)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "sweep.csv"
    if fresh and csv_path.exists():
        csv_path.unlink()
    _meta_check(out, base, fresh)

    done: set[tuple] = set()
    for r in read_rows(csv_path):
        try:
            done.add((*_key(r["n"], r["E_MPa"]), _pkey(r["pressure_kPa"])))
        except ValueError:
            continue
    todo = [
        p
        for p in params_list
        if not all((*_key(p["n"], p["E_MPa"]), _pkey(q)) in done for q in pressures)
    ]
    skipped = len(params_list) - len(todo)

    appender = _CsvAppender(csv_path)
    bar = _progress_bar(len(params_list), skipped, progress)

    def record(params, rows):
        rows = [r for r in rows if _row_key(r) not in done]  # resume: only what is missing
        appender.write(rows)
        done.update(_row_key(r) for r in rows)
        bar.update(1)
        if on_result is not None:
            on_result(params, rows)

    try:
        deadline = None if time_budget_s is None else time.monotonic() + float(time_budget_s)
        if todo:
            if dask is not None:
                _run_dask(todo, pressures, solve, geo, dask, record, deadline)
            else:
                nw = workers if workers is not None else (os.cpu_count() or 1)
                if nw < 1:
                    raise SweepError(f"workers must be at least 1, got {nw}")
                if nw == 1 or len(todo) == 1:
                    for params in todo:
                        if deadline is not None and time.monotonic() >= deadline:
                            break
                        record(params, _task(params, pressures, solve, geo))
                else:
                    nw = min(nw, len(todo))
                    _run_local(todo, pressures, solve, geo, nw, record, deadline)
    finally:
        bar.close()
        appender.close()

    rows = read_rows(csv_path)
    wanted = {_key(p["n"], p["E_MPa"]) for p in params_list}
    rows = [r for r in rows if _key(r["n"], r["E_MPa"]) in wanted]
    if rows and all((r["reason"] or "").startswith("error:") for r in rows):
        raise SweepError(f"every design failed; first: {rows[0]['reason']}")
    grid = {
        "n": sorted({int(p["n"]) for p in params_list}),
        "E_MPa": sorted({_key(0, p["E_MPa"])[1] for p in params_list}),
    }
    grid["l_over_w"] = [round(l_over_w(n, {**geo, **base}), 6) for n in grid["n"]]
    grid["E_over_mu"] = [
        round(E / float(base.get("mu_MPa", geo["mu_MPa"])), 6) for E in grid["E_MPa"]
    ]
    optimum = optimum_report(rows, pressures, grid=grid)
    have = {_row_key(r) for r in rows}
    missing = [
        {"n": int(p["n"]), "E_MPa": float(p["E_MPa"])}
        for p in params_list
        if not all((*_key(p["n"], p["E_MPa"]), _pkey(q)) in have for q in pressures)
    ]
    optimum["designs_missing"] = missing
    optimum_path = out / "optimum.json"
    optimum_path.write_text(json.dumps(optimum, indent=2) + "\n")
    heatmaps = []
    if plots:
        for p in pressures:
            path = out / f"heatmap_{p:g}kPa.png"
            plot_heatmap(rows, p, path, optimum=optimum)
            heatmaps.append(path)
    return SweepSummary(
        out_dir=out,
        csv_path=csv_path,
        optimum_path=optimum_path,
        heatmaps=heatmaps,
        designs_total=len(params_list),
        designs_run=len(todo),
        designs_skipped=skipped,
        wall_s=time.perf_counter() - t0,
        optimum=optimum,
        designs_missing=len(missing),
    )


def _row_key(r) -> tuple:
    return (*_key(r["n"], r["E_MPa"]), _pkey(r["pressure_kPa"]))


def _progress_bar(total, initial, enabled):
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency
        enabled = False
    if not enabled:

        class _Null:
            def update(self, n=1):
                pass

            def close(self):
                pass

        return _Null()
    return tqdm(
        total=total, initial=initial, desc="sweep", unit="design", file=sys.stderr, leave=True
    )


# One BLAS thread per worker: a path runs faster on one thread than on two (2.5 s against
# 2.7 s wall, half the CPU), and two workers on two threads each oversubscribe the cores.
THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def worker_pool(workers: int):
    """A pool of `workers` spawned processes with one BLAS thread each that ignore Ctrl-C
    (the parent handles it). Used by the sweep and by simulator.fit.

    Spawn, not fork: fresh workers read the thread limits before numpy loads (and nothing
    of the parent's threads or locks is inherited). Workers start on demand, so the limits
    stay set in os.environ while the pool lives (callers may restore them afterwards)."""
    import concurrent.futures as cf
    import multiprocessing as mp

    for k in THREAD_VARS:
        os.environ.setdefault(k, "1")
    return cf.ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_worker_init
    )


def expected_cost(params: dict) -> float:
    """A design's relative solve time, for the order of the work (not its results): the
    DOFs grow with n, the Newton iterations as E falls (the Figure 6 sweep: n = 12 costs
    about twice n = 8, E = 4 MPa about twice E = 10 MPa)."""
    try:
        n, E = float(params["n"]), float(params["E_MPa"])
    except (KeyError, TypeError, ValueError):
        return 0.0
    return n * (1.0 + 8.0 / max(E, 1e-9))


def _run_local(todo, pressures, solve, geo, nw, record, deadline=None):
    import concurrent.futures as cf

    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    ex = worker_pool(nw)
    futures = {}
    try:
        # longest first, so that no slow design finishes last alone on one worker; under a
        # time budget the given order (the most designs done, and a resume picks up the rest)
        order = todo if deadline is not None else sorted(todo, key=expected_cost, reverse=True)
        futures = {ex.submit(_task, p, pressures, solve, geo): p for p in order}
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        for fut in cf.as_completed(futures, timeout=timeout):
            record(futures[fut], fut.result())
    except cf.TimeoutError:  # the time budget: end the workers, keep what finished
        _stop_pool(ex, futures)
        return
    except BaseException:
        _stop_pool(ex, futures)
        raise
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    ex.shutdown(wait=True)


def _stop_pool(ex, futures) -> None:
    # Running tasks would finish a whole path first: end the workers now (Ctrl-C, budget).
    # The futures are not cancelled one by one: the pool marks them all broken itself, and
    # a cancelled one would make its manager thread raise InvalidStateError (Python 3.11).
    for proc in list((getattr(ex, "_processes", None) or {}).values()):
        proc.terminate()
    ex.shutdown(wait=False)


def _run_dask(todo, pressures, solve, geo, dask, record, deadline=None):
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        raise SweepError("--dask needs dask.distributed: pip install 'softbend[dask]'") from exc
    own = isinstance(dask, str)
    client = Client(dask, timeout="10s") if own else dask
    futures = []
    try:
        futures = [
            client.submit(
                _task,
                p,
                pressures,
                solve,
                geo,
                key=f"sweep-n{p['n']}-E{p['E_MPa']:g}-{os.getpid()}-{id(todo)}",
                pure=False,
            )
            for p in todo
        ]
        by_key = {f.key: p for f, p in zip(futures, todo)}
        for fut in as_completed(futures):
            record(by_key[fut.key], fut.result())
            if deadline is not None and time.monotonic() >= deadline:
                for f in futures:
                    f.cancel()
                break
    except BaseException:
        for f in futures:
            f.cancel()
        raise
    finally:
        if own:
            client.close()
