"""The fit's intervals, its identifiability and its lack of fit (simulator.fit calls these).

Why not s^2 (J^T J)^-1 over every step: the steps of one loading cycle share whatever the
model lacks (creep, Mullins softening, play), so their residuals are not independent and an
interval that counts each step as a replicate narrows like 1/sqrt(steps) while the bias
stays. Here the **cycle** is the replicate and a **discrepancy term** bounds the bias:

- sampling part: each replicate group g (a loading cycle; `Observations.group`) gives its own
  estimate by one Gauss-Newton step from the joint solution, theta_g = theta - (J_g^T J_g)^+
  J_g^T r_g (r = model - data; J_g, r_g: that cycle's rows). Their spread over G cycles gives
  t(0.975, G - 1) sd(theta_g) / sqrt(G).
- discrepancy part: the model is elastic; a rubber specimen is not. Its other states in the
  same runs (`Observations.reference`) are what an elastic model could equally be fitted
  to, and each shift of the parameter that fitting one of them instead would make (one
  Gauss-Newton step each) measures one effect the model lacks: the first loading against
  the conditioned cycles, the Mullins and cyclic softening; the unloading branch against
  the loading, the loop (creep lag, play), which both loadings also carry. The bias of
  the conditioned loading against the elastic state is at most the softening plus the
  whole loop, so the sum of the shifts' sizes is added to the half-width: a bias bound
  added to a random error, the conservative combination. (A first version took the
  largest shift instead; on the fit-coverage bench it missed every specimen, because the
  first loading is crept too: simulator/README.md has both numbers.)
- With one group only, the steps are the replicates (the old s^2 (J^T J)^-1) and the
  result says so (`replicate`: "step").

No interval is given where the least squares failed, stopped at its evaluation cap, or ended
on a bound (the interval of a bound value is not a confidence statement), nor for a
parameter the data cannot tell from another: |correlation| above CORRELATION_LIMIT, or an
interval wider than WIDTH_SHARE_LIMIT of its bounds. A correlated pair is reported as one
combination that is identified (with its interval) and one direction that is not (in log
space: b_mm * E_MPa^a, a power law, because stiffness-like parameters act as products).

All limits are choices, stated here and in simulator/README.md.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

# |corr| above this: the pair cannot be told apart (a choice: at 0.99 the data constrain one
# direction of the pair at least sqrt(1.99 / 0.01) = 14 times better than the other)
CORRELATION_LIMIT = 0.99
WIDTH_SHARE_LIMIT = 0.5  # a 95 % interval wider than this share of its bounds: unidentified
ON_BOUND_SHARE = 1e-3  # within this share of the bounds' width of a bound: "on the bound"
LACK_OF_FIT_P = 0.01  # lack-of-fit test p below this: systematic residuals (a choice)
MIN_VIEW_POINTS = 3  # a reference view of fewer points sets no discrepancy (a stray step)
LEVEL_KPA = 0.5  # points without a setpoint are binned to this pressure grid for the test


def t975(dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, dof)) if dof > 0 else math.inf


def _gn_shift(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The Gauss-Newton step that fits rows (J, r) (r = model - data): -(J^T J)^+ J^T r."""
    return -np.linalg.lstsq(J, r, rcond=None)[0]


def group_rows(labels: list[str], group_of: dict) -> dict[str, list[int]]:
    out: dict[str, list[int]] = defaultdict(list)
    for i, lab in enumerate(labels):
        out[str(group_of.get(lab, "all"))].append(i)
    return dict(out)


def replicate_estimates(x, J, r, groups: dict[str, list[int]]) -> dict[str, np.ndarray]:
    """Each group's own estimate: one Gauss-Newton step from x on its rows."""
    return {g: x + _gn_shift(J[idx], r[idx]) for g, idx in groups.items() if len(idx) > 0}


def view_estimates(x, J_ref, r_ref, views: list[str]) -> dict[str, np.ndarray]:
    """What fitting each reference view (first loading, down branch) instead would give."""
    out = {}
    for v in sorted(set(views)):
        idx = [i for i, w in enumerate(views) if w == v]
        if len(idx) >= max(MIN_VIEW_POINTS, J_ref.shape[1] + 1):
            out[v] = x + _gn_shift(J_ref[idx], r_ref[idx])
    return out


def functional_interval(
    w: np.ndarray,
    value: float,
    per_group: dict,
    per_view: dict,
    transform=None,
    step_cov: np.ndarray | None = None,
    step_dof: int = 0,
) -> dict:
    """Interval of w . theta (or w . transform(theta)): sampling over the groups (with one
    group: t(step_dof) sqrt(w^T step_cov w), the steps as replicates) plus the largest view
    shift. Returns value, half-widths and the 95 % interval."""
    f = transform or (lambda th: th)
    g_vals = np.array([float(w @ f(th)) for th in per_group.values()])
    G = len(g_vals)
    if G >= 2:
        sampling = t975(G - 1) * float(np.std(g_vals, ddof=1)) / math.sqrt(G)
    elif step_cov is not None:
        sampling = t975(step_dof) * math.sqrt(max(float(w @ step_cov @ w), 0.0))
    else:
        sampling = math.nan
    shifts = {v: float(w @ f(th)) - value for v, th in per_view.items()}
    disc = sum(abs(s) for s in shifts.values())  # each view bounds a different bias
    half = sampling + disc
    return {
        "value": value,
        "sampling_half": sampling,
        "discrepancy_half": disc,
        "view_shifts": shifts,
        "ci95": (value - half, value + half) if math.isfinite(half) else None,
        "replicates": G,
    }


def stop_reason(sol_status: int, message: str, max_evaluations: int) -> str | None:
    """Why no interval can be claimed for the whole fit, or None."""
    if sol_status == 0:
        return (
            f"the least squares stopped at its cap of {max_evaluations} evaluations before "
            "converging: the value is where it stopped, not a minimum"
        )
    if sol_status < 0:
        return f"the least squares failed: {message}"
    return None


def on_bound(value: float, lo: float, hi: float) -> str | None:
    """Why a parameter's value gets no interval: it sits on a bound (or None)."""
    tol = ON_BOUND_SHARE * (hi - lo)
    if value - lo <= tol:
        side, b = "lower", lo
    elif hi - value <= tol:
        side, b = "upper", hi
    else:
        return None
    return (
        f"the fit ended on its {side} bound ({value:.4g}, bound {b:g}): the data want a value "
        "beyond it or the model cannot reach them; widen --bounds"
    )


def _power_law(names, i, j, v) -> tuple[str, float]:
    """v (unit, log space) over params i, j as 'a_name * b_name^k' (k = v_j / v_i)."""
    k = v[1] / v[0] if abs(v[0]) > 1e-12 else math.inf
    return f"{names[i]} * {names[j]}^{k:.3g}", k


def combinations(names, x, cov, per_group, per_view, dof: int = 0) -> list[dict]:
    """Pairs whose |correlation| exceeds CORRELATION_LIMIT: the identified combination (the
    log-space direction of least variance, with its interval) and the direction that is not.
    """
    out = []
    if cov is None or len(names) < 2 or np.any(np.asarray(x) <= 0):
        return out
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd, sd)
    covL = cov / np.outer(x, x)  # ln theta's covariance
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) <= CORRELATION_LIMIT:
                continue
            sub = covL[np.ix_([i, j], [i, j])]
            evals, evecs = np.linalg.eigh(sub)
            v_id, v_not = evecs[:, 0], evecs[:, 1]
            if abs(v_id[0]) > 1e-12:
                v_id = v_id / v_id[0]
            if abs(v_not[0]) > 1e-12:
                v_not = v_not / v_not[0]
            w = np.zeros(len(names))
            w[i], w[j] = v_id
            xa = np.asarray(x, float)
            lnx = np.log(xa)
            lnval = float(w @ lnx)
            iv = functional_interval(
                w,
                lnval,
                per_group,
                per_view,
                # ln theta to first order about x (the delta method, as covL): a cycle's
                # estimate can wander far along the unidentified direction
                transform=lambda th, lnx=lnx, xa=xa: lnx + (th - xa) / xa,
                step_cov=covL,
                step_dof=dof,
            )
            label, k = _power_law(names, i, j, v_id)
            label_not, k_not = _power_law(names, i, j, v_not)
            ci = iv["ci95"]
            out.append(
                {
                    "params": [names[i], names[j]],
                    "correlation": round(float(corr[i, j]), 4),
                    "identified": {
                        "combination": label,
                        "exponent": k,
                        "value": math.exp(lnval),
                        "ci95": [math.exp(ci[0]), math.exp(ci[1])] if ci else None,
                    },
                    "not_identified": {
                        "direction": label_not,
                        "exponent": k_not,
                        # along it the data change by a ratio of the two variances less
                        "std_ratio": math.sqrt(max(evals[1], 0) / max(evals[0], 1e-300)),
                    },
                }
            )
    return out


# --------------------------------------------------------------------------- lack of fit


def lack_of_fit(rows: list[dict], n_params: int, reference_rows: list[dict]) -> dict | None:
    """Is the residual pattern systematic? rows: the fitted points (measured, model,
    pressure_kPa, level_kPa, group); reference_rows: the views, not fitted (view, ...).

    The statistic is the classical lack-of-fit F test with the cycles' repeats at a setpoint
    as the pure error: F = (SS_lof / (c - p)) / (SS_pe / (N - c)), c levels, N points. With no
    repeats it is a Wald-Wolfowitz runs test of the residuals' signs along the pressure. The
    pattern line names what the residuals do."""
    from scipy import stats

    pts = [r for r in rows if r.get("model") is not None and r["quantity"] == "angle_deg"]
    if len(pts) < n_params + 2:
        return None
    e = np.array([r["measured"] - r["model"] for r in pts])  # data minus model, deg
    p = np.array([r["pressure_kPa"] for r in pts])
    lev = [
        r.get("level_kPa")
        if r.get("level_kPa") is not None
        else round(r["pressure_kPa"] / LEVEL_KPA) * LEVEL_KPA
        for r in pts
    ]
    by_level: dict[float, list[int]] = defaultdict(list)
    for i, lv in enumerate(lev):
        by_level[float(lv)].append(i)
    N, c = len(e), len(by_level)
    ss_pe = sum(float(np.sum((e[idx] - e[idx].mean()) ** 2)) for idx in by_level.values())
    ss_lof = sum(len(idx) * float(e[idx].mean()) ** 2 for idx in by_level.values())
    out: dict = {}
    if N > c and c > n_params and ss_pe > 0:
        F = (ss_lof / (c - n_params)) / (ss_pe / (N - c))
        pval = float(stats.f.sf(F, c - n_params, N - c))
        out.update(test="lack-of-fit F (cycles' repeats as pure error)", statistic=F, p=pval)
        out["dof"] = [c - n_params, N - c]
        noise = math.sqrt(ss_pe / (N - c))
    else:
        order = np.argsort(p, kind="stable")
        s = np.sign(e[order])
        s = s[s != 0]
        n1, n2 = int(np.sum(s > 0)), int(np.sum(s < 0))
        runs = 1 + int(np.sum(s[1:] != s[:-1])) if s.size else 0
        n = n1 + n2
        if n1 and n2 and n > 2:
            mu = 2 * n1 * n2 / n + 1
            var = 2 * n1 * n2 * (2 * n1 * n2 - n) / (n * n * (n - 1))
            z = (runs - mu) / math.sqrt(var) if var > 0 else 0.0
            pval = float(stats.norm.cdf(z))  # too few runs: systematic
        else:
            z, pval = -math.inf, 0.0  # every residual of one sign
        out.update(test="runs test of the residual signs along the pressure", statistic=z)
        out.update(p=pval, dof=None)
        noise = float(np.std(e, ddof=1)) if N > 1 else 0.0
    out["systematic"] = bool(out["p"] < LACK_OF_FIT_P)
    out["pattern"] = _pattern(e, p, by_level, pts, reference_rows, noise)
    return out


def _pattern(e, p, by_level, pts, reference_rows, noise) -> str:
    """One line: what the residuals (data minus model) do."""
    words = []
    levels = sorted(by_level)
    means = np.array([e[by_level[lv]].mean() for lv in levels])
    if len(levels) >= 3:
        third = max(1, len(levels) // 3)
        low, high = float(means[:third].mean()), float(means[-third:].mean())
        if abs(high) > abs(low) + 2 * noise and np.corrcoef(levels, np.abs(means))[0, 1] > 0.6:
            side = "above" if high > 0 else "below"
            words.append(
                f"residuals grow along the ramp (data {side} the model by "
                f"{abs(high):.2g} deg at the top)"
            )
        elif low * high < 0 and min(abs(low), abs(high)) > noise:
            words.append(
                f"data {'above' if low > 0 else 'below'} the model at low pressure "
                f"({low:+.2g} deg), {'above' if high > 0 else 'below'} at high ({high:+.2g} deg)"
            )
    by_group: dict[str, list[float]] = defaultdict(list)
    for r, ei in zip(pts, e):
        by_group[str(r.get("group", ""))].append(float(ei))
    if len(by_group) >= 3:
        gm = [float(np.mean(v)) for v in by_group.values()]
        if abs(gm[-1] - gm[0]) > 2 * noise:
            words.append(
                f"the cycles drift ({gm[0]:+.2g} deg in the first, {gm[-1]:+.2g} in the last)"
            )
    up_mean = float(e.mean())
    for view, what in (("down branch", "down branch"), ("first loading", "first loading")):
        ref = [r for r in reference_rows if r.get("view") == view and r.get("model") is not None]
        if len(ref) < 2:
            continue
        d = float(np.mean([r["measured"] - r["model"] for r in ref])) - up_mean
        if abs(d) > 2 * max(noise, 1e-9):
            rel = "above" if d > 0 else "below"
            words.append(f"{what} {rel} the conditioned loading by {abs(d):.2g} deg on average")
    return "; ".join(words) if words else "no pattern: residuals look like noise"
