"""The fit's model: the FE angle and blocking force at measured pressures, and the
evaluator that solves several trial designs at once (simulator.fit uses both).

    model_response(design_dict, angle_kPa, force_kPa, fixture="pinned") -> dict
    with Evaluator(model_response, workers=2) as ev: ev.map(designs, angle_kPa, force_kPa)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np


class FitError(ValueError):
    """A fit that cannot be set up (bad parameter, bounds, no data); one line."""


# the FE path is solved on this grid and interpolated to the measured pressures: the angle's
# curvature a'' bounds the interpolation error by a'' h^2 / 8: about 0.03 deg/kPa^2 on the
# prototype gives 0.024 deg, 0.054 on the coarse 8 x 4 actuator 0.042 deg, below the rig's
# angle scatter (tests/test_fit_honest.py checks the bound against direct solves)
PATH_GRID_KPA = 2.5


def _pkey(p: float) -> float:
    return round(float(p), 6)


def model_response(
    design: dict,
    angle_kPa: Sequence[float],
    force_kPa: Sequence[float],
    fixture: str = "pinned",
) -> dict:
    """The model's angle (solve_path) and blocking force (held by `fixture`, one of
    simulator.FIXTURES) at the given pressures.

    Returns {"angle_deg": {p: deg}, "force_N": {p: N}, "error": None or why}; a pressure
    the model did not reach is absent. Runs in a worker: plain data in and out."""
    from simulator import Design, blocking_force, solve_path

    out: dict = {"angle_deg": {}, "force_N": {}, "error": None}
    try:
        d = Design.from_dict(design)
        if angle_kPa:
            want = sorted({_pkey(p) for p in angle_kPa})
            exact = sorted({0.0, *want})
            grid = path_grid(want)
            # the grid where it has fewer load steps (many distinct readings), else exact
            res = solve_path(d, grid if len(grid) < len(exact) else exact)
            P = np.array([pt.pressure_kPa for pt in res.points])
            A = np.array([pt.angle_deg for pt in res.points])
            top = P[-1] if P.size else -1.0
            out["angle_deg"] = {p: float(np.interp(p, P, A)) for p in want if p <= top + 1e-9}
            if not res.converged:
                out["error"] = f"path stopped at {res.last_converged_kPa:g} kPa ({res.reason})"
        if force_kPa:
            rows = blocking_force(d, sorted({0.0, *map(float, force_kPa)}), fixture=fixture)
            out["force_N"] = {_pkey(p): float(f) for p, f in rows}
    except Exception as exc:  # noqa: BLE001 - a trial design that fails is data for the fit
        out["error"] = f"{type(exc).__name__}: {exc}".replace("\n", " ")[:300]
    return out


def path_grid(pressures_kPa: Sequence[float]) -> list[float]:
    """The load steps the path is solved at when they are fewer than the distinct pressures
    wanted: the PATH_GRID_KPA nodes from 0 up to the node above the largest (the angle
    between nodes is interpolated linearly; a path's cost grows with its load steps, and
    the calibrator's readings of several cycles are all different)."""
    top = max([0.0, *map(float, pressures_kPa)])
    n = int(math.ceil(top / PATH_GRID_KPA - 1e-9))
    return [round(i * PATH_GRID_KPA, 6) for i in range(n + 1)]


ResponseFn = Callable[[dict, Sequence[float], Sequence[float]], dict]


def bounded_least_squares(fun, jac, start, lo, hi, max_evaluations: int):
    """The fits' minimiser: scipy's trust region reflective least squares inside [lo, hi],
    scaled by the bounds' widths, stopping at max_evaluations (simulator.fit, fit_law)."""
    from scipy.optimize import least_squares

    return least_squares(
        fun,
        start,
        jac=jac,
        bounds=(lo, hi),
        method="trf",
        x_scale=hi - lo,
        xtol=1e-6,
        ftol=1e-8,
        max_nfev=max_evaluations,
    )


class Evaluator:
    """Solves several designs at once: in this process (workers=1), in spawned worker
    processes with one BLAS thread each (as the sweep's), or on a Dask scheduler."""

    def __init__(self, response: ResponseFn, workers: int = 1, dask=None):
        self.response, self.workers, self.dask = response, max(1, int(workers)), dask
        self._pool = self._client = None
        self.count = 0

    def __enter__(self) -> Evaluator:
        if self.dask is not None:
            try:
                from distributed import Client
            except ImportError as exc:
                raise FitError(
                    "--dask needs dask.distributed: pip install 'softbend[dask]'"
                ) from exc
            own = isinstance(self.dask, str)
            self._client = Client(self.dask, timeout="10s") if own else self.dask
            self._own_client = own
        elif self.workers > 1:
            from simulator.sweep import worker_pool

            self._pool = worker_pool(self.workers)
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        if self._client is not None and self._own_client:
            self._client.close()

    def map(self, designs: list[dict], angle_kPa, force_kPa) -> list[dict]:
        self.count += len(designs)
        n = len(designs)
        if self._client is not None:
            futs = self._client.map(
                self.response, designs, [angle_kPa] * n, [force_kPa] * n, pure=False
            )
            return self._client.gather(futs)
        if self._pool is not None and n > 1:
            return list(self._pool.map(self.response, designs, [angle_kPa] * n, [force_kPa] * n))
        return [self.response(d, angle_kPa, force_kPa) for d in designs]
