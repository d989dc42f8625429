"""The prediction band: the manufacturing tolerances propagated to the angle and the force.

    from simulator.band import prediction_band
    band = prediction_band(Design(), [5, 10, 15, 20, 25, 30], blocking="pinned")
    band.angle[i]: {pressure_kPa, nominal, p05, p50, p95}; band.force (with blocking)
    band.to_dict()                      # the JSON of `softbend simulate --band --json`

The tolerances (simulator/tolerances.py: T, b, t and the rubber's hardness, each normal
with the band at +/-3 sigma, clipped there, independent) are the inputs; the angle path
(solve_path) and the blocking force (blocking_force) at each pressure are the outputs. Two
methods:

- "montecarlo": `samples` designs drawn from the tolerances (numpy's default_rng(seed),
  clipped at the band as the virtual rig's specimens are), each solved by the FE model;
  the quantiles of the solved values (numpy's linear interpolation). The reference.
- "surrogate" (default): a quadratic response surface in the four deviations z (in sigmas),
  fitted exactly through 9 FE solves: the nominal and +/-SURROGATE_STEP_SIGMA along each
  deviation (central differences: the gradient and the Hessian's diagonal); with
  cross_terms=True also +SURROGATE_STEP_SIGMA along each pair (15 solves: the whole
  Hessian). Then SURROGATE_DRAWS draws of z (the same distribution) through the quadratic,
  and their quantiles. The cross terms are left out by default because they are
  negligible for the prototype (measured: they move the 25 kPa band's quantiles by at most
  0.02 deg, 0.3 % of its width). 9 solves instead of 256; its agreement with a 256-sample
  Monte Carlo is measured (simulator/README.md, "Prediction bands"; tests/test_band.py on
  the recorded reference simulator/band_reference.json).

Each design's solve runs on the sweep's worker pool (simulator.sweep.worker_pool, spawned
processes with one BLAS thread) and is cached on disk, one JSON file per design, keyed by
the design, the pressures, the fixture and the simulator core's fingerprint
(`cache_dir`, default $SOFTBEND_CACHE/band or ~/.cache/softbend/band): a band asked for
again, or a Monte Carlo that shares the nominal with a surrogate, solves nothing twice.
A design whose solve fails (or does not reach a pressure) is left out of a Monte Carlo and
counted (`failed`); the surrogate cannot do without any of its 15 points and raises
BandError.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simulator.fit import model_response
from simulator.provenance import core_fingerprint
from simulator.tolerances import SIGMAS_IN_BAND, TOLERANCES, apply_deviations, tolerance_table

QUANTILES = (0.05, 0.50, 0.95)
SURROGATE_STEP_SIGMA = 1.5  # a choice: the design points sit between the band's 5/95 % (1.64)
SURROGATE_DRAWS = 20000  # draws through the quadratic (cheap; sampling error ~0.3 % of width)
DEFAULT_SAMPLES = 256
METHODS = ("surrogate", "montecarlo")
DIGITS = 6  # decimals of a drawn design's fields (the cache key)

ResponseFn = Callable[[dict, Sequence[float], Sequence[float], str], dict]


class BandError(RuntimeError):
    """A band that cannot be computed (bad arguments, a surrogate point that failed)."""


@dataclass
class BandResult:
    """The band of one design: rows per pressure for the angle (and the force)."""

    design: dict
    method: str
    pressures_kPa: list[float]
    angle: list[dict]
    force: list[dict] | None
    fixture: str | None
    solves: int  # FE designs evaluated (cached or not)
    solved: int  # of which solved now (not from the cache)
    failed: int
    samples: int  # Monte Carlo samples (or surrogate draws)
    seed: int
    wall_s: float
    notes: list[str] = field(default_factory=list)
    z: list[list[float]] | None = None  # the Monte Carlo's deviations (sigmas), if kept
    values: dict | None = None  # per-sample values {"angle_deg": [[...]], "force_N": ...}

    def to_dict(self, with_samples: bool = False) -> dict:
        d = {
            "design": self.design,
            "method": self.method,
            "quantiles": list(QUANTILES),
            "tolerances": tolerance_table(),
            "band": self.angle,  # the angle's, deg
            "force_band": self.force,  # the blocking force's, N (with blocking)
            "fixture": self.fixture,
            "solves": self.solves,
            "solved": self.solved,
            "failed": self.failed,
            "samples": self.samples,
            "seed": self.seed,
            "wall_s": round(self.wall_s, 2),
            "notes": self.notes,
        }
        if self.method == "surrogate":
            d["surrogate_step_sigma"] = SURROGATE_STEP_SIGMA
        if with_samples:
            d["z"], d["values"] = self.z, self.values
        return d

    def at(self, pressure_kPa: float, quantity: str = "angle") -> dict | None:
        rows = self.angle if quantity == "angle" else (self.force or [])
        for r in rows:
            if abs(r["pressure_kPa"] - pressure_kPa) < 1e-6:
                return r
        return None


# --------------------------------------------------------------------------- deviations


def draw_deviations(samples: int, seed: int = 0) -> np.ndarray:
    """(samples, 4) standard normal deviations, clipped at the band, in TOLERANCES' order."""
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((int(samples), len(TOLERANCES)))
    return np.clip(z, -SIGMAS_IN_BAND, SIGMAS_IN_BAND)


def surrogate_points(h: float = SURROGATE_STEP_SIGMA, cross_terms: bool = False) -> np.ndarray:
    """The design points of the quadratic: 0, +/-h e_i (9), and h (e_i + e_j) (6 more)
    with cross_terms."""
    k = len(TOLERANCES)
    pts = [np.zeros(k)]
    for i in range(k):
        for s in (1.0, -1.0):
            p = np.zeros(k)
            p[i] = s * h
            pts.append(p)
    for i, j in itertools.combinations(range(k), 2) if cross_terms else ():
        p = np.zeros(k)
        p[i] = p[j] = h
        pts.append(p)
    return np.array(pts)


def quadratic_from_points(f: np.ndarray, h: float = SURROGATE_STEP_SIGMA):
    """(f0, gradient, Hessian) of the quadratic through the points' values f (first axis:
    the points in surrogate_points' order, 9 or 15; further axes: pressures). Exact for a
    quadratic: central differences on each axis, the pair points for the cross terms (zero
    without them)."""
    k = len(TOLERANCES)
    f = np.asarray(f, float)
    f0 = f[0]
    grad = np.empty((k,) + f0.shape)
    hess = np.zeros((k, k) + f0.shape)
    cross = len(f) == 1 + 2 * k + k * (k - 1) // 2
    if not cross and len(f) != 1 + 2 * k:
        raise BandError(f"a quadratic needs 9 or 15 points, got {len(f)}")
    plus = {i: f[1 + 2 * i] for i in range(k)}
    minus = {i: f[2 + 2 * i] for i in range(k)}
    for i in range(k):
        grad[i] = (plus[i] - minus[i]) / (2 * h)
        hess[i, i] = (plus[i] - 2 * f0 + minus[i]) / h**2
    for n, (i, j) in enumerate(itertools.combinations(range(k), 2) if cross else ()):
        fij = f[1 + 2 * k + n]
        hess[i, j] = hess[j, i] = (fij - plus[i] - plus[j] + f0) / h**2
    return f0, grad, hess


def eval_quadratic(f0, grad, hess, z: np.ndarray) -> np.ndarray:
    """The quadratic at deviations z (draws, 4) -> (draws, pressures...)."""
    z = np.asarray(z, float)
    lin = np.tensordot(z, grad, axes=(1, 0))
    quad = 0.5 * np.einsum("di,dj,ij...->d...", z, z, hess)
    return f0 + lin + quad


def band_rows(pressures, nominal, values: np.ndarray) -> list[dict]:
    """[{pressure_kPa, nominal, p05, p50, p95}] from per-sample values (samples, pressures);
    NaN values (a sample that did not reach a pressure) are left out at that pressure."""
    rows = []
    for j, p in enumerate(pressures):
        col = values[:, j]
        col = col[np.isfinite(col)]
        q = np.quantile(col, QUANTILES) if len(col) else [math.nan] * 3
        rows.append(
            {
                "pressure_kPa": float(p),
                "nominal": _r(nominal[j]),
                "p05": _r(q[0]),
                "p50": _r(q[1]),
                "p95": _r(q[2]),
                "n": int(len(col)),
            }
        )
    return rows


def _r(x) -> float | None:
    x = float(x)
    return round(x, 5) if math.isfinite(x) else None


# --------------------------------------------------------------------------- solving


def default_cache_dir() -> Path:
    root = os.environ.get("SOFTBEND_CACHE") or (Path.home() / ".cache" / "softbend")
    return Path(root) / "band"


def _design_dict(design) -> dict:
    d = {f.name: getattr(design, f.name) for f in dataclasses.fields(design)}
    if not isinstance(d["layout"], str):
        d["layout"] = [str(r) for r in d["layout"]]
    return d


def _cache_key(ddict, angle_kPa, force_kPa, fixture, core) -> str:
    blob = json.dumps(
        {"d": ddict, "a": list(angle_kPa), "f": list(force_kPa), "x": fixture, "core": core},
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


def solve_designs(
    designs: list[dict],
    angle_kPa: Sequence[float],
    force_kPa: Sequence[float],
    fixture: str,
    *,
    workers: int = 2,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    response: ResponseFn | None = None,
    progress: Callable[[str], None] | None = None,
    cached_only: bool = False,
) -> tuple[list[dict], int]:
    """model_response for each design dict, from the cache or solved (worker pool), in
    order; returns (responses, how many were solved now). One progress line per design.
    cached_only: solve nothing (a design not in the cache is None)."""
    response = response or model_response
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    core = core_fingerprint() if response is model_response else "stand-in"
    keys = [_cache_key(d, angle_kPa, force_kPa, fixture, core) for d in designs]
    out: list[dict | None] = [None] * len(designs)
    if use_cache and response is model_response:
        for i, k in enumerate(keys):
            path = cache / f"resp-{k}.json"
            if path.is_file():
                try:
                    out[i] = _from_json(json.loads(path.read_text()))
                except (OSError, ValueError):
                    out[i] = None
    todo = [i for i, r in enumerate(out) if r is None]
    if cached_only:
        return out, 0  # type: ignore[return-value]
    done = [0]
    total = len(designs)

    def record(i, r):
        out[i] = r
        done[0] += 1
        if use_cache and response is model_response and not r.get("error"):
            cache.mkdir(parents=True, exist_ok=True)
            tmp = cache / f".resp-{keys[i]}.{os.getpid()}.tmp"
            tmp.write_text(json.dumps(_to_json(r)))
            os.replace(tmp, cache / f"resp-{keys[i]}.json")
        if progress:
            a = r.get("angle_deg") or {}
            top = a.get(max(a)) if a else None
            tail = f"{top:.2f} deg at {max(a):g} kPa" if top is not None else "no angle"
            err = f", {r['error']}" if r.get("error") else ""
            progress(f"band: design {done[0]}/{len(todo)} solved ({total} in all): {tail}{err}")

    if todo and workers > 1 and len(todo) > 1:
        from simulator.sweep import THREAD_VARS, worker_pool

        saved = {k: os.environ.get(k) for k in THREAD_VARS}
        pool = worker_pool(min(workers, len(todo)))
        try:
            futs = {
                pool.submit(response, designs[i], list(angle_kPa), list(force_kPa), fixture): i
                for i in todo
            }
            for fut in cf.as_completed(futs):
                record(futs[fut], fut.result())
        except BaseException:  # Ctrl-C: end the workers now, as the sweep does
            from simulator.sweep import _stop_pool

            _stop_pool(pool, futs)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    else:
        for i in todo:
            record(i, response(designs[i], list(angle_kPa), list(force_kPa), fixture))
    return out, len(todo)  # type: ignore[return-value]


def _to_json(r: dict) -> dict:
    return {
        "angle_deg": {str(k): v for k, v in r.get("angle_deg", {}).items()},
        "force_N": {str(k): v for k, v in r.get("force_N", {}).items()},
        "error": r.get("error"),
    }


def _from_json(r: dict) -> dict:
    return {
        "angle_deg": {float(k): v for k, v in r.get("angle_deg", {}).items()},
        "force_N": {float(k): v for k, v in r.get("force_N", {}).items()},
        "error": r.get("error"),
    }


def _values(resp: dict, key: str, pressures) -> np.ndarray:
    got = resp.get(key) or {}
    return np.array(
        [abs(got[round(float(p), 6)]) if round(float(p), 6) in got else math.nan for p in pressures]
    )


# --------------------------------------------------------------------------- the band


def prediction_band(
    design,
    pressures_kPa: Sequence[float],
    *,
    blocking: str | None = None,
    method: str = "surrogate",
    samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
    workers: int = 2,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    response: ResponseFn | None = None,
    progress: Callable[[str], None] | None = None,
    keep_samples: bool = False,
    cross_terms: bool = False,
) -> BandResult:
    """The band of `design` (a simulator.Design) at `pressures_kPa` (> 0, at most 30):
    the angle's, and with `blocking` (a fixture of simulator.FIXTURES) the blocking
    force's. `response` replaces the FE model (tests; the signature of
    simulator.fit.model_response)."""
    if method not in METHODS:
        raise BandError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    pressures = sorted({round(float(p), 6) for p in pressures_kPa if float(p) > 0})
    if not pressures:
        raise BandError("the band needs at least one pressure above 0 kPa")
    if method == "montecarlo" and not 2 <= int(samples) <= 100000:
        raise BandError(f"--samples must be between 2 and 100000, got {samples}")
    t0 = time.monotonic()
    fixture = blocking or "pinned"
    force_kPa = pressures if blocking else []
    if method == "surrogate":
        z = surrogate_points(cross_terms=cross_terms)
    else:
        z = np.vstack([np.zeros(len(TOLERANCES)), draw_deviations(samples, seed)])
    names = list(TOLERANCES)
    designs, notes, bad = [], [], []
    for row in z:
        try:
            d = apply_deviations(design, dict(zip(names, row)), digits=DIGITS)
            designs.append(_design_dict(d))
        except ValueError as exc:  # DesignError: a draw that breaks a design rule
            designs.append(None)
            bad.append(str(exc))
    if method == "surrogate" and bad:
        raise BandError(f"a surrogate point breaks a design rule: {bad[0]}")
    idx = [i for i, d in enumerate(designs) if d is not None]
    got, solved = solve_designs(
        [designs[i] for i in idx],
        pressures,
        force_kPa,
        fixture,
        workers=workers,
        cache_dir=cache_dir,
        use_cache=use_cache,
        response=response,
        progress=progress,
    )
    resp: list[dict | None] = [None] * len(designs)
    for i, r in zip(idx, got):
        resp[i] = r
    angle = np.array([_values(r, "angle_deg", pressures) if r else _nan(pressures) for r in resp])
    force = (
        np.array([_values(r, "force_N", pressures) if r else _nan(pressures) for r in resp])
        if blocking
        else None
    )
    failed_rows = ~np.isfinite(angle).all(axis=1)
    if force is not None:
        failed_rows |= ~np.isfinite(force).all(axis=1)
    if not np.isfinite(angle[0]).all() or (force is not None and not np.isfinite(force[0]).all()):
        why = (resp[0] or {}).get("error") or "no solve"
        raise BandError(f"the nominal design did not solve at every pressure: {why}")
    if method == "surrogate":
        if failed_rows.any():
            i = int(np.argmax(failed_rows))
            why = (resp[i] or {}).get("error") or "no solve"
            raise BandError(f"surrogate point {i} did not solve at every pressure: {why}")
        zz = draw_deviations(SURROGATE_DRAWS, seed)
        a_vals = eval_quadratic(*quadratic_from_points(angle), zz)
        f_vals = eval_quadratic(*quadratic_from_points(force), zz) if force is not None else None
        n_samples = SURROGATE_DRAWS
        failed = 0
    else:
        a_vals, f_vals = angle[1:], (force[1:] if force is not None else None)
        failed = int(failed_rows[1:].sum())
        n_samples = int(samples)
        if failed:
            notes.append(
                f"{failed} of {samples} Monte Carlo designs did not solve at every pressure "
                "(left out where they did not reach)"
            )
    if bad:
        notes.append(f"{len(bad)} drawn designs broke a design rule: {bad[0]}")
    keep = keep_samples and method == "montecarlo"
    return BandResult(
        design=_design_dict(design),
        method=method,
        pressures_kPa=pressures,
        angle=band_rows(pressures, angle[0], a_vals),
        force=band_rows(pressures, force[0], f_vals) if force is not None else None,
        fixture=fixture if blocking else None,
        solves=len(idx),
        solved=solved,
        failed=failed,
        samples=n_samples,
        seed=int(seed),
        wall_s=time.monotonic() - t0,
        notes=notes,
        z=z[1:].round(6).tolist() if keep else None,
        values=(
            {
                "angle_deg": np.round(a_vals, 5).tolist(),
                "force_N": None if f_vals is None else np.round(f_vals, 5).tolist(),
            }
            if keep
            else None
        ),
    )


def _nan(pressures) -> np.ndarray:
    return np.full(len(pressures), math.nan)


def compare_bands(reference: list[dict], other: list[dict]) -> list[dict]:
    """Per pressure, each quantile's difference other - reference in % of the reference's
    width (p95 - p05): the agreement criterion (within 10 %)."""
    out = []
    for r, o in zip(reference, other):
        width = r["p95"] - r["p05"]
        row = {"pressure_kPa": r["pressure_kPa"], "width": round(width, 5)}
        for q in ("p05", "p50", "p95"):
            row[f"{q}_diff_pct_of_width"] = (
                round(100.0 * (o[q] - r[q]) / width, 2) if width > 0 else None
            )
        out.append(row)
    return out
