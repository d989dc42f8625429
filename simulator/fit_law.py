"""The rubber-law fit: a specimen's whole history (its precondition and ramp runs, in the
order they ran) against the elastic path read at the rubber law's effective pressure
(simulator.rubber), the Mullins softening and the play fitted with the Design fields, the
creep taken from the material with its uncertainty.

Why: an elastic model fitted to a rubber specimen's conditioned cycles reads the rubber's
softening (Mullins, cyclic, creep) as a more flexible design: on the fit-coverage bench b_mm
came out 12 % low on every specimen. The softening is not noise and no interval arithmetic
on an elastic fit removes a bias; the model must have it. Which parts of the law the data
can tell from the design, measured on the prototype (simulator/README.md):

- the Mullins softening (mullins_max) is what the first loading and the conditioned cycles
  differ by; the first loading is virgin rubber, so the pair pins both the design and the
  softening (correlation with b_mm 0.07): fitted;
- the play (play_kPa) is the loop between the up and down branches: fitted (correlation
  with b_mm -0.36 once the creep is fixed);
- the creep fraction scales every loading alike, as the design does: with both free their
  correlation is 0.99, the data cannot tell them apart on a ramp of equal holds. It is the
  material's (RubberParams.creep_fraction, a dwell test's number) with its uncertainty
  CREEP_FRACTION_SD, carried into every interval as a Type B term: the shift of the fit
  if the creep were CREEP_U95 higher (a Gauss-Newton step, added to the half-width as the
  discrepancy views are, simulator.fit_intervals).
- the law's shape (LAW_SHAPE: cyclic_max, creep_tau_s, mullins_width_kPa) is held at the
  material's values: fitted in the main vector it would widen the cycles' spread many
  times over (cyclic_max correlates 0.82 with b_mm; on one specimen +/- 3.6 % instead of
  +/- 1 %). What a wrong shape costs is a discrepancy term instead: the shift that fitting
  the shape too would make (one Gauss-Newton step on all the data, its columns added; no
  FE solve). A law of the right shape moves it by noise (0.06-0.2 % of b_mm on the
  prototype); a wrong one by about its bias, with the sign that points back.

The cycle is the replicate (each phase's cycle its own group; the first loading's cycle
is one of them), every step is fitted (first loading, conditioned cycles, down branches):
the law explains them all, so no reference view is left over for the discrepancy term.

    fit_specimen(base, obs, ["b_mm"], bounds, rubber=None, **fit_design's options)
      -> simulator.fit.FitResult: fit_history when obs carries a history, else fit_design
    fit_history(base, obs, ["b_mm"], bounds, law=RubberLaw()) -> simulator.fit.FitResult
    with result.model "elastic + rubber law", result.rubber {name: {...}}
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from simulator import fit_intervals
from simulator.fit_model import (
    PATH_GRID_KPA,
    Evaluator,
    FitError,
    _pkey,
    bounded_least_squares,
    model_response,
)
from simulator.rubber import RubberParams, effective_pressures

RUBBER_FITTED = ("mullins_max", "play_kPa")
RUBBER_BOUNDS = {"mullins_max": (0.0, 0.4), "play_kPa": (0.0, 2.0)}
# the material's creep fraction: 0.06 (RubberParams) with this standard uncertainty, a
# choice of the order a dwell test on a few coupons gives (about 8 % of it)
CREEP_FRACTION_SD = 0.005
CREEP_U95 = 1.96 * CREEP_FRACTION_SD
RUBBER_FD_STEP = {"mullins_max": 1e-3, "play_kPa": 2e-3, "creep_fraction": 1e-3}
# the law's shape: held at the material's values; the shift fitting them too would make is
# a discrepancy term of the interval (fit_history)
LAW_SHAPE = ("cyclic_max", "creep_tau_s", "mullins_width_kPa")
PATH_HEADROOM = 1.3  # the path is solved to this x the largest reading (the law's top)


@dataclass
class RubberLaw:
    """What the fit takes of the rubber: the material's law, which of it is fitted (with
    bounds), and the stated 95 % half-widths of the fixed parameters it carries."""

    params: RubberParams = field(default_factory=RubberParams)
    fitted: tuple[str, ...] = RUBBER_FITTED
    bounds: dict = field(default_factory=lambda: dict(RUBBER_BOUNDS))
    u95: dict = field(default_factory=lambda: {"creep_fraction": CREEP_U95})
    shape: tuple[str, ...] = LAW_SHAPE


def fit_specimen(base, obs, names, bounds: dict | None = None, *, rubber=None, **options):
    """The fit the observations ask for: through the rubber law (fit_history, law `rubber`,
    None: RubberLaw()) when they carry a history (rig.fit_runs' rubber-law reading), else
    the elastic simulator.fit.fit_design. options: fit_design's keywords."""
    from simulator.fit import fit_design

    if obs.history:
        return fit_history(base, obs, names, bounds, law=rubber, **options)
    return fit_design(base, obs, names, bounds, **options)


def path_nodes(obs) -> list[float]:
    """The load steps the path is solved at: PATH_GRID_KPA nodes to PATH_HEADROOM x the
    largest reading of the history (the law's effective pressure runs above the reading)."""
    top = max([0.0, *(e[2] for e in _steps(obs))])
    n = int(math.ceil(PATH_HEADROOM * top / PATH_GRID_KPA - 1e-9)) + 1
    return [round(i * PATH_GRID_KPA, 6) for i in range(n + 1)]


def fit_history(
    base,
    obs,
    names,
    bounds: dict | None = None,
    law: RubberLaw | None = None,
    *,
    x0: dict | None = None,
    workers: int = 1,
    dask=None,
    response=None,
    fixture: str = "pinned",
    max_evaluations: int = 40,
    progress: Callable[[str], None] | None = None,
):
    """Fit `names` (Design fields) and the law's fitted parameters to the whole history in
    `obs` (Observations.history; obs.angle: every step with an angle, any phase or branch).
    Force points, if any, are the elastic model's at their measured pressure."""
    from simulator.fit import (
        DEFAULT_BOUNDS,
        FAILED_RESIDUAL,
        FD_RELATIVE_STEP,
        SIGMA_ANGLE_DEG,
        SIGMA_FORCE_N,
        Observations,
        _design_dict,
        _summarise,
        check_setup,
        screen_pressures,
    )

    law = law or RubberLaw()
    names = list(names)
    rnames = list(law.fitted)
    bounds = {
        k: tuple(map(float, (bounds or {}).get(k, DEFAULT_BOUNDS.get(k, (0, 0))))) for k in names
    }
    screened, _, warnings = screen_pressures(obs)  # the force points' zero band, and checks
    check_setup(base, names, bounds, screened)
    reading_of = {lab: p for lab, _, p in _steps(obs)}
    missing = [lab for _, _, lab in obs.angle if lab not in reading_of]
    if missing:
        raise FitError(f"{len(missing)} fitted angle(s) are not in the run's history")
    allb = {**bounds, **{k: tuple(law.bounds[k]) for k in rnames}}
    every = names + rnames
    lo = np.array([allb[k][0] for k in every])
    hi = np.array([allb[k][1] for k in every])
    start = [float((x0 or {}).get(k, getattr(base, k))) for k in names]
    start += [float(getattr(law.params, k)) for k in rnames]
    start = np.clip(np.array(start), lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo))
    nodes = path_nodes(obs)
    force_kPa = sorted({_pkey(p) for p, _, _ in screened.force})
    ne = len(names)
    say = progress or (lambda msg: None)
    cache: dict[tuple, dict] = {}

    def peff(theta: dict, fixed: RubberParams) -> dict[str, float]:
        params = dataclasses.replace(fixed, **theta)
        out: dict[str, float] = {}
        for entries in obs.history.values():
            steps = [e for e in entries if isinstance(e, tuple)]
            vals = effective_pressures(
                [(e[1], e[2]) if isinstance(e, tuple) else e for e in entries], params
            )
            out.update({lab: v for (lab, _, _), v in zip(steps, vals)})
        return out

    def residuals(resp: dict, theta: dict, fixed: RubberParams = law.params):
        """(weighted residuals, model values, the effective pressure of each angle point);
        fixed: the law's parameters not fitted (default the material's)"""
        path = sorted(resp["angle_deg"].items())
        P = np.array([p for p, _ in path])
        A = np.array([a for _, a in path])
        pe = peff(theta, fixed)
        r, model, where = [], [], []
        for _, v, lab in obs.angle:
            q = pe[lab]
            m = float(np.interp(q, P, A)) if P.size and q <= P[-1] + 1e-9 else None
            model.append(m)
            where.append(q)
            r.append(FAILED_RESIDUAL if m is None else (m - v) / SIGMA_ANGLE_DEG)
        for p, v, _ in screened.force:
            m = resp["force_N"].get(_pkey(p))
            model.append(m)
            r.append(FAILED_RESIDUAL if m is None else (m - v) / SIGMA_FORCE_N)
        return np.asarray(r, float), model, where

    def theta_of(x) -> dict:
        return {k: float(v) for k, v in zip(rnames, x[ne:])}

    model = response or functools.partial(model_response, fixture=fixture)
    with Evaluator(model, workers, dask) as ev:

        def responses(points: list[np.ndarray]) -> list[dict]:
            keys = [tuple(np.round(x[:ne], 12)) for x in points]
            todo = {k: x for k, x in zip(keys, points) if k not in cache}
            if todo:
                got = ev.map(
                    [_design_dict(base, names, x[:ne]) for x in todo.values()], nodes, force_kPa
                )
                cache.update(dict(zip(todo, got)))
            return [cache[k] for k in keys]

        def fun(x):
            r = residuals(responses([x])[0], theta_of(x))[0]
            say(
                "  ".join(f"{k} {v:.5g}" for k, v in zip(every, x))
                + f"  rms {math.sqrt(float(np.mean(r**2))):.4g}"
            )
            return r

        def jac(x):
            r0 = residuals(responses([x])[0], theta_of(x))[0]
            h = FD_RELATIVE_STEP * np.maximum(np.abs(x), 1e-3 * (hi - lo))
            for j, k in enumerate(rnames):
                h[ne + j] = RUBBER_FD_STEP.get(k, 1e-3) * (hi[ne + j] - lo[ne + j])
            h = np.where(x + h <= hi, h, -h)
            pts = [x + h[j] * np.eye(len(x))[j] for j in range(len(x))]
            got = responses(pts[:ne])  # the design's columns: FE solves, all at once
            cols = [residuals(g, theta_of(pt))[0] for g, pt in zip(got, pts[:ne])]
            base_resp = responses([x])[0]  # the law's columns: the same path
            cols += [residuals(base_resp, theta_of(pt))[0] for pt in pts[ne:]]
            return np.column_stack([(c - r0) / h[j] for j, c in enumerate(cols)])

        sol = bounded_least_squares(fun, jac, start, lo, hi, max_evaluations)
        x = sol.x
        J = jac(x)
        resp = responses([x])[0]
        evaluations = ev.count
    theta = theta_of(x)
    r, mvals, where = residuals(resp, theta)
    # the material's fixed parameters: where the fit would go if each were u95 higher
    views = {}
    cov_ok = np.linalg.matrix_rank(J) == len(every)
    for k, u in law.u95.items():
        if not cov_ok or not u:
            continue
        step = RUBBER_FD_STEP.get(k, 1e-3)
        moved = dataclasses.replace(law.params, **{k: getattr(law.params, k) + step})
        dr = (residuals(resp, theta, moved)[0] - r) / step
        views[f"{k} +{u:.3g} (the material's, not fitted)"] = x + fit_intervals._gn_shift(J, dr * u)
    # the law's shape, held at the material's values: where fitting it too would move the
    # fit (one Gauss-Newton step on all the data with its columns added; its parameters'
    # own values are not claimed). A law of the right shape moves it by noise only.
    shape = [k for k in law.shape if k not in rnames and k not in law.u95]
    if cov_ok and shape:
        cols = []
        for k in shape:
            step = RUBBER_FD_STEP.get(k, 1e-3) * max(1.0, abs(getattr(law.params, k)))
            moved = dataclasses.replace(law.params, **{k: getattr(law.params, k) + step})
            cols.append((residuals(resp, theta, moved)[0] - r) / step)
        J_ext = np.column_stack([J, *cols])
        if np.linalg.matrix_rank(J_ext) == J_ext.shape[1]:
            step_all = fit_intervals._gn_shift(J_ext, r)
            views[f"the law's shape fitted too ({', '.join(shape)})"] = x + step_all[: len(x)]
    # the solved view for the shared summary: each angle point at its effective pressure
    solved = Observations(
        angle=[(q, v, lab) for q, (_, v, lab) in zip(where, obs.angle)],
        force=list(screened.force),
        pressure_std_kPa=dict(obs.pressure_std_kPa),
        group=dict(obs.group),
        level_kPa=dict(obs.level_kPa),
    )
    solved_resp = {
        "angle_deg": {_pkey(q): m for q, m in zip(where, mvals) if m is not None},
        "force_N": resp["force_N"],
        "error": resp.get("error"),
    }
    stop = fit_intervals.stop_reason(int(sol.status), str(sol.message), max_evaluations)
    readings = [reading_of[lab] for _, _, lab in obs.angle] + [p for p, _, _ in screened.force]
    res = _summarise(
        base,
        solved,
        every,
        allb,
        x,
        J,
        solved_resp,
        evaluations,
        sol.message,
        readings,
        None,
        stop,
        extra_views=views,
    )
    res.status, res.warnings = int(sol.status), warnings
    res.model = "elastic + rubber law"
    res.rubber = {"fitted": {}, "fixed": {}}
    for k in rnames:
        fp = res.params.pop(k)
        if fp.why_not and fit_intervals.on_bound(fp.value, *fp.bounds):
            fp.why_not = (
                f"the fit ended on its bound ({fp.value:.4g}; {fp.bounds[0]:g}..{fp.bounds[1]:g},"
                " the law's physical range): the data show no more of it than that"
            )
        res.rubber["fitted"][k] = {
            "value": fp.value,
            "ci95": list(fp.ci95) if fp.ci95 else None,
            "bounds": list(fp.bounds),
            "why_not": fp.why_not,
        }
        res.design.pop(k, None)
    for k, v in law.params.to_dict().items():
        if k not in rnames:
            res.rubber["fixed"][k] = {"value": v, "u95": law.u95.get(k)}
    res.identifiable = all(v.identifiable for v in res.params.values())
    for row in res.residuals:  # what the model was solved at is the law's pressure
        row["effective_pressure_kPa"] = row.pop("pressure_kPa")
        row["pressure_kPa"] = row["measured_pressure_kPa"]
    return res


def _steps(obs) -> list[tuple[str, float, float]]:
    """The history's steps (label, duration_s, reading_kPa), its Rest and Restart left out."""
    return [e for entries in obs.history.values() for e in entries if isinstance(e, tuple)]
