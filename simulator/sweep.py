"""Parameter sweeps over designs (the paper's Figure 6): n x E x pressures.

(About 940 lines, over the 700 limit since the warm start came in this session: the chains
share the CSV writer, the time budget, the worker pool and the rows with the one-design
tasks. The split that is next: the rows and the pool into sweep_rows.py / sweep_pool.py,
then the warm start (the "warm start" section) into sweep_warm.py above them; moving the
warm start alone would make an import circle with the rows it writes.)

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


_REAL_SOLVE = real_solve  # the warm start is the default solve's (not a stand-in's)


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
        error = _error_text(exc)
    return design_rows(params, targets, res, error, time.perf_counter() - t0, geo)


def _error_text(exc: BaseException) -> str:
    return f"error: {type(exc).__name__}: {exc}".replace("\n", " ")[:300]


def design_rows(params: dict, targets: Sequence[float], res, error, wall: float, geo) -> list[dict]:
    """One design's CSV rows (one per target pressure) from its PathResult-shaped `res`
    (None with `error` when the solve raised)."""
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


# --------------------------------------------------------------------------- warm start
#
# Designs that share n share the mesh and differ only in the lattice's modulus: a chain of
# them (one n, E in increasing order) is solved in one task, each design after the first
# by Newton at each report pressure from its neighbour's converged state there (the
# secant in E through the two before it as the predictor, and the neighbour's state alone
# when that fails; the neighbour's LU as the preconditioner)
# instead of a continuation from 0 kPa. A warm-started design is kept only when every
# pressure converges within WARM_MAXIT iterations to the solver's normal tolerance, the
# angle grows with the pressure and the tangent at the top pressure is positive definite
# (the stable branch: no negative pivot of its LU); else, and whenever the neighbour did
# not reach every pressure (a limit point, a failure) the design takes the full
# continuation, `simulator.solve_path`'s own. Its iterations and wall time count the
# warm attempt too.

WARM_MAXIT = 10  # Newton iterations a warm-started pressure may take (a load step: 15)
CHAINS_PER_WORKER = 6  # chains in the local pool: about this many per worker


@dataclass
class _Solved:
    """A design solved in a chain, kept for its neighbour: its problem (LU, order) and
    its converged states at the report pressures; None states when it did not reach them."""

    E_MPa: float
    problem: Any
    states: dict | None
    lus: dict = field(default_factory=dict)  # pressure: the LU its Newton ended with there
    design: Any = None


def _problem_of(design):
    from simulator.geometry import build_model
    from simulator.path import DEFAULT_NSUB, DEFAULT_TUBE_NODES, _rings
    from simulator.solver import Problem

    model = build_model(design, nsub=DEFAULT_NSUB, tube_nodes=DEFAULT_TUBE_NODES)
    model.info["rings"] = _rings(model, design)
    return Problem(model)


def _problem_like(old, old_design, design):
    """The Problem of `design` made from its neighbour's when the two differ only in
    E_MPa (the same mesh): the model's section stiffnesses replaced (geometry.beam_section,
    as build_model computes them), everything else shared; else a Problem built afresh.
    tests/test_sweep_warm.py checks it against a fresh one (energy, gradient, tangent)."""
    import copy
    import dataclasses

    import numpy as np

    from simulator.geometry import beam_section

    if old is None or old_design is None or old_design.replace(E_MPa=design.E_MPa) != design:
        return _problem_of(design)
    m = old.model
    ne = len(m.beams)
    EA, GJ, EIy, EIz = beam_section(design.E_MPa, design.nu, design.b_mm, design.t_mm)
    model = dataclasses.replace(
        m,
        EA=np.full(ne, EA),
        GJ=np.full(ne, GJ),
        EIy=np.full(ne, EIy),
        EIz=np.full(ne, EIz),
        info=dict(m.info),
    )
    pb = copy.copy(old)
    pb.model = model
    pb.beam_p = {**old.beam_p, "EA": model.EA, "GJ": model.GJ, "EIy": model.EIy}
    pb.beam_p["EIz"] = model.EIz
    pb.n_iterations = pb.n_factorizations = pb.n_krylov = 0
    pb.__dict__.pop("warm_lus", None)
    return pb


def _result(design, problem, states, iterations, t0, steps=0):
    from simulator.path import PathResult, point_of

    return PathResult(
        design=design,
        points=[point_of(problem, s, p) for p, s in states],
        converged=True,
        last_converged_kPa=float(states[-1][0]),
        reason=None,
        dofs=problem.nred,
        wall_s=time.perf_counter() - t0,
        newton_iterations=iterations,
        steps=steps,
    )


def full_path(design, path: list[float]):
    """`simulator.solve_path(design, path)` (its continuation and volume control:
    simulator.path.follow_path), also returning what a neighbour's warm start needs:
    (result, problem, {pressure: State}), problem and states None unless every pressure was
    reached under pressure control."""
    from simulator.path import follow_path
    from simulator.solver import pressure_targets

    problem = _problem_of(design)
    res, states = follow_path(problem, design, pressure_targets(path))
    return res, (problem if states is not None else None), states


def _positive_definite(problem, s, load) -> tuple[bool, Any]:
    """Is the tangent at s positive definite (the branch stable)? The signs of the LU's
    pivots are the inertia when SuperLU kept the diagonal pivots (symmetric mode), else
    the lowest eigenvalue says. Also returns the LU (the next design's preconditioner)."""
    import numpy as np

    _, K = problem.assemble(s, load)
    try:
        lu = problem.factorize(K, s)
    except RuntimeError:
        return False, None
    problem.n_factorizations += 1
    inner = getattr(lu, "lu", lu)
    perm_r, U = getattr(inner, "perm_r", None), getattr(inner, "U", None)
    if perm_r is not None and U is not None and np.array_equal(perm_r, np.arange(len(perm_r))):
        return bool(np.all(U.diagonal() > 0)), lu
    lam = problem.lowest_eigenvalue(s, load)
    return bool(np.isfinite(lam) and lam > 0), lu


def warm_path(design, path: list[float], prev: _Solved, before: _Solved | None = None):
    """Solve `design` at the pressures of `path` by Newton from the neighbour's states.

    Returns (result, problem, states) when the warm start is accepted (see above), else
    (None, None, iterations spent)."""
    from simulator.solver import pressure_targets

    t0 = time.perf_counter()
    targets = [p for p in pressure_targets(path) if p > 0]
    if prev.states is None or any(p not in prev.states for p in targets):
        return None, None, 0
    old = prev.problem
    problem = _problem_like(old, prev.design, design)
    if problem is not old and old.nred == problem.nred and old._nnz == problem._nnz:
        problem._perm, problem._perm_map = old._perm, old._perm_map  # the same mesh: share
        problem._lu = old._lu  # the order and the LU
    lus = {}
    E = float(design.E_MPa)
    scale = None
    if before is not None and before.states is not None and before.E_MPa != prev.E_MPa:
        scale = (E - prev.E_MPa) / (prev.E_MPa - before.E_MPa)
    states, its = {}, 0
    for p in reversed(targets):  # from the top: the kept LU is the neighbour's there
        guesses = [prev.states[p]]
        if scale is not None and p in before.states:  # the secant in E first, then without
            inc = scale * problem.secant(before.states[p], prev.states[p])
            guesses.insert(0, problem.apply(prev.states[p], inc))
        if prev.lus.get(p) is not None and problem._perm is old._perm:
            problem._lu = prev.lus[p]  # the neighbour's tangent at this pressure
        for guess in guesses:
            s, ok, k, _ = problem.newton(guess, p, maxit=WARM_MAXIT)
            its += k
            if ok:
                break
        if not ok:
            return None, None, its
        states[p], lus[p] = s, problem._lu
    angles = [float(states[p].R[problem.model.master][2, 2]) for p in targets]
    if any(b >= a for a, b in zip(angles, angles[1:])):  # cos(angle) must fall with p
        return None, None, its
    stable, lu = _positive_definite(problem, states[targets[-1]], targets[-1])
    if not stable:
        return None, None, its
    problem._lu = lus[targets[-1]] = lu
    problem.warm_lus = lus
    ordered = [(0.0, problem.reference())] if 0.0 in pressure_targets(path) else []
    ordered += [(p, states[p]) for p in targets]
    res = _result(design, problem, ordered, its, t0)
    return res, problem, dict(ordered)


def chain_results(chain: Sequence[dict], pressures_kPa: Sequence[float], geo, warm=True):
    """Solve a chain of designs (one n, E increasing), each warm-started from the one
    before when it can; yields (params, rows, start) per design, start "warm" or "path"."""
    from simulator import Design

    targets = sorted({float(p) for p in pressures_kPa})
    path = [0.0, *[p for p in targets if p > 0]]
    prev = before = None
    for params in chain:
        t0 = time.perf_counter()
        res, error, start, solved = None, None, "path", None
        try:
            design = Design(**params)
            spent = 0
            if warm and prev is not None:
                try:
                    res, problem, states = warm_path(design, path, prev, before)
                except Exception:  # noqa: BLE001 - in doubt: the full continuation
                    res, states = None, 0
                if res is not None:
                    start = "warm"
                else:
                    spent = states
            if res is None:
                res, problem, states = full_path(design, path)
                res.newton_iterations += spent
                res.wall_s = time.perf_counter() - t0
            solved = _Solved(float(params["E_MPa"]), problem, states, design=design)
            if problem is not None:  # a full path's last LU is of its top pressure
                top = max(states)
                solved.lus = getattr(problem, "warm_lus", None) or {top: problem._lu}
        except Exception as exc:  # noqa: BLE001 - one failed design must not end the sweep
            res, error = None, _error_text(exc)
        rows = design_rows(params, targets, res, error, time.perf_counter() - t0, geo)
        for r in rows:
            r["start"] = start
        if solved is not None and solved.states:
            if prev is not None:
                prev.problem, prev.lus = None, {}  # two back: only its states (predictor)
            before, prev = prev, solved
        else:
            before = prev = None
        yield params, rows, start


_QUEUE = None  # a chain worker's queue to the parent: one (params, rows) per design


def _chain_task(chain, pressures_kPa, geo):
    count = 0
    for params, rows, _ in chain_results(chain, pressures_kPa, geo):
        _QUEUE.put((params, rows))
        count += 1
    return count


def _chain_worker_init(queue):
    global _QUEUE
    _worker_init()
    _QUEUE = queue


def make_chains(todo: Sequence[dict], tasks: int, given: bool = False) -> list[list[dict]]:
    """The designs as chains: grouped by everything but E (the same mesh), E increasing,
    each group cut into runs of about equal size so that there are about `tasks` chains.
    Order (with `given`: that of their first design in `todo`): first the chains that
    start at their group's softest design, whose full continuation is the longest task
    (the only limit point of Figure 6, n = 6, E = 4 MPa, takes 10 s, a warm-started design
    0.3-0.6 s), the smaller n (the larger cells, nearer a limit point) first; then the
    others, the costliest first (`expected_cost`), so that the short ones end the sweep."""
    groups: dict = {}
    for p in todo:
        key = json.dumps({k: v for k, v in p.items() if k != "E_MPa"}, sort_keys=True, default=str)
        groups.setdefault(key, []).append(p)
    per = max(1, math.ceil(tasks / max(len(groups), 1)))
    chains, softest = [], []
    for members in groups.values():
        members = sorted(members, key=lambda p: float(p["E_MPa"]))
        k = min(per, len(members))
        size = math.ceil(len(members) / k)
        cut = [members[i : i + size] for i in range(0, len(members), size)]
        chains += cut
        softest.append(cut[0])
    if given:
        first = {id(p): i for i, p in enumerate(todo)}
        return sorted(chains, key=lambda c: min(first[id(p)] for p in c))
    heads = {id(c[0]) for c in softest}

    def order(c):
        if id(c[0]) in heads:
            return (0, float(c[0].get("n", 0)), 0.0)
        return (1, 0.0, -sum(expected_cost(p) for p in c))

    return sorted(chains, key=order)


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
    starts: dict = field(default_factory=dict)  # "n/E": "warm" | "path", designs run chained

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
            "designs_warm": sum(v == "warm" for v in self.starts.values()),
            "starts": dict(self.starts),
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
    warm_start: bool = True,
) -> SweepSummary:
    """Run every design in `params_list` over `pressures_kPa`; see the module docstring.

    workers: local processes (default: the CPU count; 1 runs in this process).
    dask: a scheduler address or a distributed.Client; then `workers` is ignored.
    fresh: discard an existing sweep.csv instead of resuming from it.
    on_result(params, rows) is called in this process after each design is written.
    time_budget_s: stop after this long (running designs are ended, pending ones dropped);
    the CSV keeps what finished, the summary counts the designs left out, a rerun resumes.
    warm_start: with the default solve (`solve=None`) in local workers or this process,
    solve the designs in chains of one n, each from its neighbour in E (see "warm start"
    above; the same angles within the solver's tolerance); the rows given to on_result
    then carry "start" ("warm" or "path"), and the summary's `starts` says it per design.
    Ignored with a solve function or on Dask (one task per design, as before).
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

    starts: dict[str, str] = {}

    def record(params, rows):
        if rows and "start" in rows[0]:
            starts[f"{int(params['n'])}/{float(params['E_MPa']):g}"] = rows[0]["start"]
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
                chained = warm_start and solve is None and real_solve is _REAL_SOLVE
                given = deadline is not None  # a time budget keeps the given order
                if chained and nw == 1:
                    for chain in make_chains(todo, 1, given):
                        if deadline is not None and time.monotonic() >= deadline:
                            break
                        for params, rows, _ in chain_results(chain, pressures, geo):
                            record(params, rows)
                            if deadline is not None and time.monotonic() >= deadline:
                                break
                elif chained:
                    chains = make_chains(todo, CHAINS_PER_WORKER * nw, given)
                    _run_chains(chains, pressures, geo, min(nw, len(chains)), record, deadline)
                elif nw == 1 or len(todo) == 1:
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
        starts=starts,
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


def worker_pool(workers: int, queue=None):
    """A pool of `workers` spawned processes with one BLAS thread each that ignore Ctrl-C
    (the parent handles it). Used by the sweep and by simulator.fit.

    Spawn, not fork: fresh workers read the thread limits before numpy loads (and nothing
    of the parent's threads or locks is inherited). Workers start on demand, so the limits
    stay set in os.environ while the pool lives (callers may restore them afterwards)."""
    import concurrent.futures as cf
    import multiprocessing as mp

    for k in THREAD_VARS:
        os.environ.setdefault(k, "1")
    if queue is not None:  # the sweep's chains: each worker reports per design on it
        return cf.ProcessPoolExecutor(
            max_workers=workers,
            mp_context=mp.get_context("spawn"),
            initializer=_chain_worker_init,
            initargs=(queue,),
        )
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
        _restore_env(saved)
    ex.shutdown(wait=True)


def _run_chains(chains, pressures, geo, nw, record, deadline=None):
    """The chains on `nw` local workers, the costliest first (the given order); each
    design is recorded as it finishes (the workers report on a queue), so that a time
    budget or Ctrl-C keeps every finished design."""
    import multiprocessing as mp
    import queue as queue_mod

    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    q = mp.get_context("spawn").Queue()
    ex = worker_pool(nw, queue=q)
    futures = {}
    try:
        futures = {ex.submit(_chain_task, c, pressures, geo): c for c in chains}
        left = sum(len(c) for c in chains)
        pending = set(futures)
        idle_since = None
        while left > 0:
            wait = 0.5
            if deadline is not None:
                wait = min(wait, deadline - time.monotonic())
                if wait <= 0:  # the time budget: end the workers, keep what finished
                    _stop_pool(ex, futures)
                    return
            try:
                params, rows = q.get(timeout=wait)
            except queue_mod.Empty:
                for f in [f for f in pending if f.done()]:
                    pending.discard(f)
                    f.result()  # a worker's crash ends the sweep, as with one-design tasks
                if not pending:  # every chain returned: its last reports are in flight
                    idle_since = idle_since or time.monotonic()
                    if time.monotonic() - idle_since > 30.0:
                        raise SweepError("a worker's reports were lost") from None
                continue
            record(params, rows)
            left -= 1
    except BaseException:
        _stop_pool(ex, futures)
        raise
    finally:
        _restore_env(saved)
    ex.shutdown(wait=True)
    q.close()


def _restore_env(saved: dict) -> None:
    """The thread variables as they were before the pool was made (None: unset)."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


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
