"""Fit Design fields to measurements: bounded nonlinear least squares on the FE model.

    from simulator.fit import Observations, fit_design
    obs = Observations(angle=[(p_kPa, angle_deg, label), ...], force=[(p_kPa, force_N, label)])
    result = fit_design(Design(), obs, ["b_mm"], bounds={"b_mm": (1.0, 1.95)}, workers=2)
    result.params["b_mm"].value, .ci95, result.identifiable, result.correlations, result.design

The residuals are the model minus the measurement, angles in deg divided by SIGMA_ANGLE_DEG
and forces in N divided by SIGMA_FORCE_N (a choice: the relative weight of the two kinds of
data). scipy.optimize.least_squares (trust region reflective, inside the bounds) minimises
their sum of squares. Its Jacobian is by forward finite differences, one model solve per
parameter, all solved at once: in worker processes set up as the sweep's (spawned, one BLAS
thread each), or on a Dask cluster. The model (simulator.fit_model) solves the FE path on a
PATH_GRID_KPA grid and interpolates to the measured pressures.

The intervals (simulator.fit_intervals): the cycle is the replicate (Observations.group),
not the step, and a discrepancy term (the shift that fitting the first loading or the down
branch instead would make) bounds the bias of an elastic model on a rubber specimen; with
one group only the steps are the replicates (s^2 (J^T J)^-1, Student's t) and
result.replicate says "step". No interval where the least squares failed, stopped at
max_evaluations or ended on a bound (result.no_interval says which), where J is rank
deficient, where an interval is wider than WIDTH_SHARE_LIMIT of the bounds, or for a pair
correlated beyond CORRELATION_LIMIT: that pair is result.combinations, one identified
combination (b_mm * E_MPa^a, with its interval) and one direction that is not.
result.lack_of_fit: is the residual pattern systematic (the lack-of-fit F test with the
cycles' repeats as pure error), the statistic, and one line naming the pattern.

Measured pressures near zero: a calibrator at rest reads noise around zero (-0.005 kPa is
an ordinary rest reading). A reading with |p| <= zero_band_kPa(std) = max(ZERO_BAND_SIGMAS
x the step's calibrator standard deviation, ZERO_BAND_MIN_KPA) = max(3 std, 0.05 kPa) is
solved at 0 kPa; a pressure below -zero_band_kPa(std) is not noise (a calibrator offset or
a fault): that point is left out of the fit with a warning naming it (FitResult.warnings),
the rest is fitted. screen_pressures does both; fit_design calls it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from simulator import fit_intervals

# the model and the evaluator live in simulator.fit_model; re-exported (this module's API)
from simulator.fit_model import (  # noqa: F401
    PATH_GRID_KPA,
    Evaluator,
    FitError,
    ResponseFn,
    _pkey,
    bounded_least_squares,
    model_response,
    path_grid,
)

SIGMA_ANGLE_DEG = 1.0  # weight of an angle residual (choice: about the rig's angle scatter)
SIGMA_FORCE_N = 0.05  # weight of a force residual (choice: about the load cell's scatter)
FAILED_RESIDUAL = 1e3  # a pressure the model did not reach: far off, so the fit leaves it
FD_RELATIVE_STEP = 2e-3  # finite-difference step, relative to the parameter's value
RANK_TOLERANCE = 1e-8  # a singular value below this times the largest: rank deficient
ZERO_BAND_SIGMAS = 3.0  # a reading within 3 standard deviations of zero is zero...
ZERO_BAND_MIN_KPA = 0.05  # ...and at least within 0.05 kPa (a step of one reading has no std)

# Plausible ranges (SIMULATOR_NOTES.md: T 1-2.5 mm, b and t 1-2.2 mm with b < g, g about
# 2 mm; E within Table 1, 30A-90A). Used when --bounds does not name a parameter.
DEFAULT_BOUNDS = {
    "T_mm": (1.0, 2.5),
    "b_mm": (1.0, 1.95),
    "t_mm": (1.0, 2.2),
    "g_mm": (1.6, 2.6),
    "E_MPa": (1.15, 19.46),
    "mu_MPa": (0.02, 0.1),
}
FITTABLE = tuple(DEFAULT_BOUNDS)


@dataclass
class Observations:
    """Measured points: (pressure_kPa, value, label) with label e.g. "run-id step 3"."""

    angle: list[tuple[float, float, str]] = field(default_factory=list)
    force: list[tuple[float, float, str]] = field(default_factory=list)
    # label -> standard deviation (kPa) of the pressure readings of that point's step (the
    # calibrator's noise): sets the point's zero band; absent: ZERO_BAND_MIN_KPA alone
    pressure_std_kPa: dict[str, float] = field(default_factory=dict)
    # label -> the replicate it belongs to ("RUN cycle 2"): the cycle, not the step, is the
    # replicate of the intervals (simulator.fit_intervals); absent: one group
    group: dict[str, str] = field(default_factory=dict)
    # label -> the step's setpoint (kPa): the levels of the lack-of-fit test
    level_kPa: dict[str, float] = field(default_factory=dict)
    # angle points not fitted, other states of the same specimen (view "first loading",
    # "down branch"): (pressure_kPa, angle_deg, label, view); they set the discrepancy term
    reference: list[tuple[float, float, str, str]] = field(default_factory=list)
    # the rubber-law fit (simulator.fit_law): a specimen's history, its steps in order
    # (label, duration_s, reading_kPa), every step (fitted or not), with a
    # simulator.rubber.Rest or Restart between runs; the law is driven through it
    history: dict[str, list] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.angle) + len(self.force)


def zero_band_kPa(std_kPa: float | None = None) -> float:
    """Half-width of the band around 0 kPa within which a reading is zero for the model:
    max(ZERO_BAND_SIGMAS * std_kPa, ZERO_BAND_MIN_KPA)."""
    std = std_kPa if std_kPa is not None and math.isfinite(std_kPa) and std_kPa > 0 else 0.0
    return max(ZERO_BAND_SIGMAS * std, ZERO_BAND_MIN_KPA)


def screen_pressures(obs: Observations) -> tuple[Observations, list[float], list[str]]:
    """(the points the model is solved at, the measured pressure of each point kept (angles
    then forces, in their order), warnings). A reading within its zero band becomes 0 kPa;
    one below it (a truly negative pressure) is left out, with a warning naming its label."""
    out = Observations(
        pressure_std_kPa=dict(obs.pressure_std_kPa),
        group=dict(obs.group),
        level_kPa=dict(obs.level_kPa),
    )
    for p, v, label, view in obs.reference:  # not fitted: a reading in its zero band is 0
        p = float(p)
        if abs(p) <= zero_band_kPa(obs.pressure_std_kPa.get(label)):
            out.reference.append((0.0, v, label, view))
        elif p > 0:
            out.reference.append((p, v, label, view))
    measured: list[float] = []
    warnings: list[str] = []
    for src, dst in ((obs.angle, out.angle), (obs.force, out.force)):
        for p, v, label in src:
            p = float(p)
            band = zero_band_kPa(obs.pressure_std_kPa.get(label))
            if abs(p) <= band:
                dst.append((0.0, v, label))
            elif p < 0:
                warnings.append(
                    f"{label}: the pressure read {p:g} kPa, below zero by more than its noise "
                    f"band ({band:.3g} kPa): not a pressure the actuator can have, left out "
                    "of the fit"
                )
                continue
            else:
                dst.append((p, v, label))
            measured.append(p)
    return out, measured, warnings


@dataclass
class FittedParam:
    value: float
    ci95: tuple[float, float] | None  # None when not identifiable
    std: float | None
    bounds: tuple[float, float]
    identifiable: bool
    why_not: str | None = None
    # the interval's parts (simulator.fit_intervals): the cycles' spread and the bias bound
    sampling_half: float | None = None
    discrepancy_half: float | None = None
    view_shifts: dict = field(default_factory=dict)  # view -> shift of the value fitting it


@dataclass
class FitResult:
    params: dict[str, FittedParam]
    design: dict  # the fitted Design's fields
    rms_deg: float | None  # rms of the angle residuals at the solution (deg)
    rms_N: float | None  # rms of the force residuals (N)
    residuals: list[dict]  # per data point: quantity, label, pressure, measured, model
    correlations: dict[str, dict[str, float]]
    identifiable: bool
    jacobian_rank: int
    evaluations: int
    message: str
    warnings: list[str] = field(default_factory=list)  # points left out, and why
    replicate: str = "step"  # "cycle" (the groups) or "step" (one group only)
    replicates: int = 0  # how many
    no_interval: str | None = None  # why the fit claims no interval at all (cap, bound, ...)
    lack_of_fit: dict | None = None  # simulator.fit_intervals.lack_of_fit
    combinations: list[dict] = field(default_factory=list)  # correlated pairs
    reference: list[dict] = field(default_factory=list)  # the views' rows, not fitted
    status: int = 1  # scipy least_squares status (0: the cap, < 0: failed)
    model: str = "elastic"  # or "elastic + rubber law" (simulator.fit_law)
    rubber: dict = field(default_factory=dict)  # the law's fitted and fixed parameters

    def to_dict(self) -> dict:
        return {
            "params": {
                k: {
                    "value": v.value,
                    "ci95": list(v.ci95) if v.ci95 else None,
                    "std": v.std,
                    "bounds": list(v.bounds),
                    "identifiable": v.identifiable,
                    "why_not": v.why_not,
                    "sampling_half": v.sampling_half,
                    "discrepancy_half": v.discrepancy_half,
                    "view_shifts": v.view_shifts,
                }
                for k, v in self.params.items()
            },
            "rms_deg": self.rms_deg,
            "rms_N": self.rms_N,
            "identifiable": self.identifiable,
            "jacobian_rank": self.jacobian_rank,
            "correlations": self.correlations,
            "residuals": self.residuals,
            "evaluations": self.evaluations,
            "message": self.message,
            "warnings": self.warnings,
            "replicate": self.replicate,
            "replicates": self.replicates,
            "no_interval": self.no_interval,
            "lack_of_fit": self.lack_of_fit,
            "combinations": self.combinations,
            "reference": self.reference,
            "model": self.model,
            "rubber": self.rubber,
            "design": self.design,
        }


# --------------------------------------------------------------------------- the fit


def _design_dict(base, names, x) -> dict:
    d = {f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
    if not isinstance(d["layout"], str):
        d["layout"] = list(d["layout"])
    d.update({k: float(v) for k, v in zip(names, x)})
    return d


def check_setup(base, names: Sequence[str], bounds: dict, obs: Observations) -> None:
    """Refuse, with one line, a fit that cannot run (before anything is solved)."""
    from simulator.design import DesignError

    if not names:
        raise FitError("no parameter to fit (--params)")
    for k in names:
        if k not in FITTABLE:
            raise FitError(f"cannot fit {k!r}: fittable are {', '.join(FITTABLE)}")
        lo, hi = bounds[k]
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise FitError(f"bounds of {k} must be finite with LO < HI, got {lo:g}:{hi:g}")
    if len(set(names)) != len(names):
        raise FitError("a parameter is named twice in --params")
    if len(obs) == 0:
        raise FitError("no measured point to fit (no loading step with an angle or a force)")
    if len(obs) <= len(names):
        raise FitError(
            f"{len(obs)} measured points cannot fit {len(names)} parameters with an interval "
            "(need more points than parameters)"
        )
    from simulator import Design

    for k in names:
        for v in bounds[k]:
            try:
                Design.from_dict(_design_dict(base, [k], [v]))
            except DesignError as exc:
                raise FitError(f"{k} = {v:g} (a bound) is not a valid design: {exc}") from None


def _residuals(resp: dict, obs: Observations) -> tuple[np.ndarray, list[float | None]]:
    r, model = [], []
    for pts, key, sigma in (
        (obs.angle, "angle_deg", SIGMA_ANGLE_DEG),
        (obs.force, "force_N", SIGMA_FORCE_N),
    ):
        for p, v, _ in pts:
            m = resp[key].get(_pkey(p))
            model.append(m)
            r.append(FAILED_RESIDUAL if m is None else (m - v) / sigma)
    return np.asarray(r, float), model


def fit_design(
    base,
    obs: Observations,
    names: Sequence[str],
    bounds: dict | None = None,
    *,
    x0: dict | None = None,
    workers: int = 1,
    dask=None,
    response: ResponseFn | None = None,
    fixture: str = "pinned",
    max_evaluations: int = 40,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit `names` (Design fields) of `base` to `obs`. response(design_dict, angle_kPa,
    force_kPa) is the model (default model_response, the FE solver, the blocking force held
    by `fixture`); bounds default to
    DEFAULT_BOUNDS; x0 (default: base's values, clipped into the bounds) starts the fit.
    Pressures are screened first (screen_pressures): readings within the calibrator's noise
    of zero are 0 kPa, truly negative ones are left out and named in result.warnings.

    Observations with a history (rig.fit_runs' rubber-law reading) are
    simulator.fit_law's (fit_specimen dispatches); given here they are refused."""
    if obs.history:
        raise FitError(
            "these observations carry a history for the rubber law: fit them with "
            "simulator.fit_law.fit_specimen (or fit_history)"
        )
    names = list(names)
    bounds = {
        k: tuple(map(float, (bounds or {}).get(k, DEFAULT_BOUNDS.get(k, (0, 0))))) for k in names
    }
    obs, measured, warnings = screen_pressures(obs)
    check_setup(base, names, bounds, obs)
    lo = np.array([bounds[k][0] for k in names])
    hi = np.array([bounds[k][1] for k in names])
    start = np.array([float((x0 or {}).get(k, getattr(base, k))) for k in names])
    start = np.clip(start, lo + 1e-3 * (hi - lo), hi - 1e-3 * (hi - lo))
    angle_kPa = sorted(
        {_pkey(p) for p, _, _ in obs.angle} | {_pkey(p) for p, _, _, _ in obs.reference}
    )
    force_kPa = sorted({_pkey(p) for p, _, _ in obs.force})
    cache: dict[tuple, dict] = {}
    say = progress or (lambda msg: None)

    model = response or functools.partial(model_response, fixture=fixture)
    with Evaluator(model, workers, dask) as ev:

        def responses(points: list[np.ndarray]) -> list[dict]:
            todo = [x for x in points if tuple(x) not in cache]
            if todo:
                got = ev.map([_design_dict(base, names, x) for x in todo], angle_kPa, force_kPa)
                cache.update({tuple(x): g for x, g in zip(todo, got)})
            return [cache[tuple(x)] for x in points]

        def fun(x):
            r = _residuals(responses([x])[0], obs)[0]
            say(
                "  ".join(f"{k} {v:.5g}" for k, v in zip(names, x))
                + f"  rms {math.sqrt(float(np.mean(r**2))):.4g}"
            )
            return r

        def steps(x):
            # forward differences, stepping inward where a bound is near
            h = FD_RELATIVE_STEP * np.maximum(np.abs(x), 1e-3 * (hi - lo))
            return np.where(x + h <= hi, h, -h)

        def shifted(x):
            h = steps(x)
            return h, [x + h[j] * np.eye(len(x))[j] for j in range(len(x))]

        def jac(x, rows=_residuals):
            h, pts = shifted(x)
            r0 = fun(x) if tuple(x) not in cache else rows(cache[tuple(x)], obs)[0]
            cols = [rows(g, obs)[0] for g in responses(pts)]
            return np.column_stack([(c - r0) / h[j] for j, c in enumerate(cols)])

        sol = bounded_least_squares(fun, jac, start, lo, hi, max_evaluations)
        x = sol.x
        J = jac(x)
        J_ref = jac(x, _reference_residuals) if obs.reference else None
        resp = responses([x])[0]
        evaluations = ev.count
    stop = fit_intervals.stop_reason(int(sol.status), str(sol.message), max_evaluations)
    res = _summarise(
        base, obs, names, bounds, x, J, resp, evaluations, sol.message, measured, J_ref, stop
    )
    res.status = int(sol.status)
    res.warnings = warnings
    return res


def _reference_residuals(resp: dict, obs: Observations) -> tuple[np.ndarray, list]:
    """The reference views' weighted residuals (model - data), as _residuals."""
    r, model = [], []
    for p, v, _, _ in obs.reference:
        m = resp["angle_deg"].get(_pkey(p))
        model.append(m)
        r.append(FAILED_RESIDUAL if m is None else (m - v) / SIGMA_ANGLE_DEG)
    return np.asarray(r, float), model


def _summarise(
    base,
    obs,
    names,
    bounds,
    x,
    J,
    resp,
    evaluations,
    message,
    measured=None,
    J_ref=None,
    stop: str | None = None,
    extra_views: dict | None = None,
) -> FitResult:
    """The FitResult at x: intervals, identifiability, lack of fit. extra_views: name ->
    the full parameter vector an effect the fit does not estimate would move x to (a Type B
    term of the discrepancy, simulator.fit_law's material parameters)."""
    r, model = _residuals(resp, obs)
    m, p = len(r), len(names)
    dof = m - p
    sv = np.linalg.svd(J, compute_uv=False)
    rank = int(np.sum(sv > RANK_TOLERANCE * (sv[0] if sv.size and sv[0] > 0 else 1.0)))
    failed = [i for i, v in enumerate(model) if v is None]
    labels = [lab for _, _, lab in obs.angle] + [lab for _, _, lab in obs.force]
    groups = fit_intervals.group_rows(labels, obs.group)
    cov = None
    if rank == p and dof > 0 and not failed:
        s2 = float(r @ r) / dof
        cov = s2 * np.linalg.inv(J.T @ J)
    per_group: dict = {}
    per_view: dict = {}
    ref_r, ref_model = _reference_residuals(resp, obs) if obs.reference else (np.zeros(0), [])
    if cov is not None and len(groups) >= 2:
        per_group = fit_intervals.replicate_estimates(x, J, r, groups)
    if cov is not None and J_ref is not None and all(v is not None for v in ref_model):
        per_view = fit_intervals.view_estimates(x, J_ref, ref_r, [v for *_, v in obs.reference])
    if cov is not None and extra_views:
        per_view.update(extra_views)
    replicate = "cycle" if per_group else "step"
    params, corr = {}, {}
    for j, k in enumerate(names):
        lo, hi = bounds[k]
        why = None
        ci = std = None
        parts: dict = {}
        if failed:
            why = f"the model did not reach {len(failed)} measured point(s): {resp['error']}"
        elif rank < p:
            why = f"the Jacobian is rank deficient ({rank} of {p}): the data cannot tell it apart"
        elif stop:
            why = stop
        elif fit_intervals.on_bound(float(x[j]), lo, hi):
            why = fit_intervals.on_bound(float(x[j]), lo, hi)
        elif cov is not None:
            std = math.sqrt(max(cov[j, j], 0.0))
            if per_group:
                w = np.eye(p)[j]
                parts = fit_intervals.functional_interval(w, float(x[j]), per_group, per_view)
                ci = parts["ci95"]
            else:  # one replicate group: the steps (s^2 (J^T J)^-1) plus the views' shifts
                parts = fit_intervals.functional_interval(
                    np.eye(p)[j], float(x[j]), {}, per_view, step_cov=cov, step_dof=dof
                )
                ci = parts["ci95"]
            share = fit_intervals.WIDTH_SHARE_LIMIT
            if ci is not None and ci[1] - ci[0] > share * (hi - lo):
                why = (
                    f"its 95 % interval ({ci[0]:.4g} .. {ci[1]:.4g}) is wider than "
                    f"{100 * share:.0f} % of its bounds ({lo:g} .. {hi:g})"
                )
        params[k] = FittedParam(
            value=float(x[j]),
            ci95=None if why else ci,
            std=std,
            bounds=(lo, hi),
            identifiable=why is None,
            why_not=why,
            sampling_half=parts.get("sampling_half"),
            discrepancy_half=parts.get("discrepancy_half"),
            view_shifts=parts.get("view_shifts", {}),
        )
    combos = []
    if cov is not None:
        sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
        c = cov / np.outer(sd, sd)
        corr = {
            a: {b: round(float(c[i, j]), 4) for j, b in enumerate(names)}
            for i, a in enumerate(names)
        }
        combos = fit_intervals.combinations(names, x, cov, per_group, per_view, dof)
        for cb in combos:  # never both "identifiable": one combination is, one direction not
            a, b = cb["params"]
            for k, other in ((a, b), (b, a)):
                fp = params[k]
                why = (
                    f"cannot be told apart from {other} (correlation {cb['correlation']:+.3f}"
                    f", limit {fit_intervals.CORRELATION_LIMIT}): only "
                    f"{cb['identified']['combination']} is identified"
                )
                fp.identifiable, fp.ci95 = False, None
                fp.why_not = why if fp.why_not is None else f"{fp.why_not}; {why}"
    rows = []
    points = [("angle_deg", pt) for pt in obs.angle] + [("force_N", pt) for pt in obs.force]
    measured = measured or [pt[0] for _, pt in points]
    for (key, (pkpa, v, label)), mv, mp in zip(points, model, measured):
        rows.append(
            {
                "quantity": key,
                "label": label,
                "pressure_kPa": pkpa,  # what the model was solved at (0 in the zero band)
                "measured_pressure_kPa": mp,
                "measured": v,
                "model": mv,
                "residual": None if mv is None else mv - v,
                "group": obs.group.get(label),
                "level_kPa": obs.level_kPa.get(label),
            }
        )
    ref_rows = [
        {
            "quantity": "angle_deg",
            "view": view,
            "label": label,
            "pressure_kPa": pkpa,
            "measured": v,
            "model": mv,
            "residual": None if mv is None else mv - v,
        }
        for (pkpa, v, label, view), mv in zip(obs.reference, ref_model)
    ]

    def rms(key):
        v = [
            row["residual"]
            for row in rows
            if row["quantity"] == key and row["residual"] is not None
        ]
        return math.sqrt(sum(e * e for e in v) / len(v)) if v else None

    design = _design_dict(base, names, x)
    return FitResult(
        params=params,
        design=design,
        rms_deg=rms("angle_deg"),
        rms_N=rms("force_N"),
        residuals=rows,
        correlations=corr,
        identifiable=all(v.identifiable for v in params.values()),
        jacobian_rank=rank,
        evaluations=evaluations,
        message=str(message),
        replicate=replicate,
        replicates=len(per_group) if per_group else m,
        no_interval=stop,
        lack_of_fit=fit_intervals.lack_of_fit(rows, p, ref_rows) if not failed else None,
        combinations=combos,
        reference=ref_rows,
    )


def design_toml(design: dict, header: str = "") -> str:
    """A Design TOML file (what `simulate --design` reads) for the fields in `design`."""
    from simulator import Design

    names = [f.name for f in dataclasses.fields(Design)]
    lines = [f"# {ln}" if ln else "#" for ln in header.splitlines()]
    lines.append("[design]")
    for k in names:
        v = design[k]
        if isinstance(v, str):
            lines.append(f'{k} = "{v}"')
        elif isinstance(v, list | tuple):
            lines.append(f"{k} = [" + ", ".join(f'"{r}"' for r in v) + "]")
        elif isinstance(v, int) and not isinstance(v, bool):
            lines.append(f"{k} = {v}")
        else:
            lines.append(f"{k} = {float(v)!r}")
    return "\n".join(lines) + "\n"
