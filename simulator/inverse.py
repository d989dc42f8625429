"""Inverse design: the Design that does what a target file asks (`softbend design`).

    from simulator.targets import read_target_file
    from simulator.inverse import design_search
    out = design_search(read_target_file("target.toml"), workers=2, progress=print)
    out.best, out.candidates, out.verified, out.evaluations, out.took_s, out.to_dict()

Every evaluation is a full FE solve (solve_path to the targets' pressures, and
solve_blocking for a force target). The search, in three stages:

1. Screen: every discrete choice (hardness x n x layout) is solved at the two ends of the
   box of continuous fields ([vary]: all at lo, all at hi; once, at the base values, when
   nothing varies).
2. Refine: the most promising choices (by the targets' values interpolated linearly
   between the two ends; REFINE_CHOICES of them) are refined in the continuous fields by
   a bounded Gauss-Newton on the targets' misses with a Broyden (secant) Jacobian, started
   from the linear model through the screening points, REFINE_EVALS solves at most each.
3. Verify: the best design is solved again from scratch, on another load path (steps of
   VERIFY_STEP_KPA, and without the limit-point tracing), from its Design TOML as written.

Ranking (a choice): designs that meet every target and hard limit first, among them the
one deepest inside the trusted range (smallest max(stretch / 2.3, beam strain / 0.05),
simulator.targets.TRUST); then the others by their total miss (root sum of squares of
each target's miss in units of its tolerance).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from simulator.targets import (
    TRUST,
    Target,
    TargetSpec,
    angle_at_station,
    direction_deg,
    station_angles,
    trust_report,
)

REFINE_CHOICES = 6  # discrete choices refined in the continuous fields
REFINE_EVALS = 5  # solves per refined choice at most
GOOD_ENOUGH = 0.25  # a value target within a quarter of its tolerance ends the refinement
VERIFY_STEP_KPA = 2.5
MAX_CANDIDATES = 5
MISS_CAP = 1e3  # the miss of a prediction that did not reach its pressure


# --------------------------------------------------------------------------- one evaluation


def evaluate(
    fields: dict,
    targets: list[Target],
    limits: dict,
    *,
    rotate_for: float | None = None,
    step_kPa: float | None = None,
) -> dict:
    """Solve one design for the targets; a plain dict (it crosses process boundaries).

    `rotate_for`: a direction (deg) that a search layout may be turned to face: the map is
    turned by the whole number of cells nearest to it after the solve (see layouts.py), and
    the design and its predicted direction say so. `step_kPa`: report every step_kPa too
    (the verifying solve's other load path)."""
    from simulator import Design, solve_blocking, solve_path
    from simulator.layouts import rotated

    t0 = time.perf_counter()
    design = Design.from_dict(fields)
    pressures = {0.0, *(t.at_kPa for t in targets)}
    if step_kPa:
        top = max(pressures)
        pressures |= {round(step_kPa * i, 9) for i in range(1, int(top / step_kPa) + 1)}
    pressures = sorted(pressures)
    res = solve_path(design, pressures, trace_limit=step_kPa is None)
    at = {round(p.pressure_kPa, 9): i for i, p in enumerate(res.points)}
    top_i = [i for p, i in at.items() if p <= max(t.at_kPa for t in targets) + 1e-9]
    stations = {}
    values: list[float | None] = []
    rotation = 0
    forces = {}
    for fixture in sorted({t.fixture for t in targets if t.quantity == "force_N"}):
        ps = sorted({0.0, *(t.at_kPa for t in targets if t.fixture == fixture)})
        b = solve_blocking(design, ps, fixture=fixture)
        forces[fixture] = {round(p.pressure_kPa, 9): p.force_N for p in b.points}
    for t in targets:
        i = at.get(round(t.at_kPa, 9))
        if t.quantity == "force_N":
            values.append(forces[t.fixture].get(round(t.at_kPa, 9)))
        elif i is None:
            values.append(None)
        elif t.quantity == "direction_deg":
            d = direction_deg(res.points[i].tip_mm)
            if d is not None and rotate_for is not None:
                k = round(((rotate_for - d + 180.0) % 360.0 - 180.0) / (360.0 / design.m))
                rotation = k % design.m
                d = (d + rotation * 360.0 / design.m) % 360.0
            values.append(d)
        else:
            if i not in stations:
                stations[i] = station_angles(res, i)
            s = 1.0 if t.station is None else t.station
            values.append(res.points[i].angle_deg if s == 1.0 else angle_at_station(stations[i], s))
    if rotation:
        fields = {**fields, "layout": list(rotated(design.layout, rotation))}
    pts = [res.points[i] for i in top_i] or res.points
    return {
        "design": fields,
        "values": values,
        "max_stretch": max(p.max_stretch for p in pts),
        "max_beam_strain": max(p.max_beam_strain for p in pts),
        "converged": res.converged,
        "reason": res.reason,
        "limit_kPa": res.limit_kPa,
        "rotation_cells": rotation,
        "stations": {f"{res.points[i].pressure_kPa:g}": st for i, st in stations.items()},
        "newton_iterations": res.newton_iterations,
        "wall_s": time.perf_counter() - t0,
    }


def _safe_evaluate(fields, targets, limits, rotate_for=None):
    try:
        return evaluate(fields, targets, limits, rotate_for=rotate_for)
    except Exception as exc:  # noqa: BLE001 - one failed design must not end the search
        return {
            "design": fields,
            "values": [None] * len(targets),
            "error": f"{type(exc).__name__}: {exc}"[:300],
        }


def residuals(pred: dict, targets: list[Target], limits: dict) -> np.ndarray:
    """Each target's miss in units of its tolerance (capped), then the hard limits' excess."""
    r = [t.residual(v) for t, v in zip(targets, pred["values"])]
    for key, lim in (
        ("max_stretch", limits.get("max_stretch")),
        ("max_beam_strain", limits.get("max_beam_strain")),
    ):
        if lim is not None:
            v = pred.get(key)
            r.append(math.inf if v is None else max(0.0, (v - lim) / (0.05 * lim)))
    return np.clip(
        np.nan_to_num(np.array(r, float), nan=MISS_CAP, posinf=MISS_CAP, neginf=-MISS_CAP),
        -MISS_CAP,
        MISS_CAP,
    )


def meets_all(pred: dict, targets: list[Target], limits: dict) -> bool:
    if "error" in pred:
        return False
    ok = all(t.meets(v) for t, v in zip(targets, pred["values"]))
    for key, lim in (
        ("max_stretch", limits.get("max_stretch")),
        ("max_beam_strain", limits.get("max_beam_strain")),
    ):
        if lim is not None and not (pred.get(key) is not None and pred[key] <= lim):
            ok = False
    return ok


def trust_excess(pred: dict) -> float:
    """max(stretch / its doubt, beam strain / its doubt): below 1 inside the trusted range."""
    s, e = pred.get("max_stretch"), pred.get("max_beam_strain")
    if s is None or e is None:
        return math.inf
    return max(s / TRUST["stretch"]["doubted_above"], e / TRUST["beam_strain"]["doubted_above"])


def rank_key(pred: dict, targets, limits) -> tuple:
    met = meets_all(pred, targets, limits)
    miss = float(np.linalg.norm(residuals(pred, targets, limits)))
    return (0, trust_excess(pred), miss) if met else (1, miss, trust_excess(pred))


# --------------------------------------------------------------------------- the search


@dataclass
class Choice:
    """One discrete choice: hardness, n and layout; the continuous fields vary within it."""

    label: str
    fields: dict  # Design fields without the continuous ones
    rotate_for: float | None = None

    def at(self, vary: dict, u) -> dict:
        f = dict(self.fields)
        for (k, (lo, hi)), ui in zip(vary.items(), u):
            f[k] = lo + float(ui) * (hi - lo)
        return f


def _aim(t: Target) -> float:
    """The direction a search layout is turned toward: the value, or the middle of the
    min/max bounds (or the one bound given)."""
    if t.value is not None:
        return t.value
    bounds = [b for b in (t.min, t.max) if b is not None]
    return sum(bounds) / len(bounds)


def choices(spec: TargetSpec) -> list[Choice]:
    from simulator.layouts import layout_family
    from simulator.materials import shore_to_E_MPa

    grades = spec.hardness or [None]
    direction = next((_aim(t) for t in spec.targets if t.quantity == "direction_deg"), None)
    out = []
    for h in grades:
        for n in spec.n_values:
            base = {**spec.base, "n": n}
            if h is not None:
                base["E_MPa"] = shore_to_E_MPa(h)
            if spec.layout == "search":
                lays = layout_family(n, int(spec.base["m"]))
            else:
                lays = [(spec.layout if isinstance(spec.layout, str) else "map", spec.layout)]
            for name, lay in lays:
                label = " ".join(x for x in (h, f"n {n}", name) if x)
                f = {**base, "layout": lay if isinstance(lay, str) else list(lay)}
                out.append(Choice(label, f, direction if spec.layout == "search" else None))
    return out


@dataclass
class DesignSearch:
    spec: TargetSpec
    best: dict
    candidates: list[dict]
    verified: dict | None
    evaluations: int
    took_s: float
    log: list[dict] = field(default_factory=list, repr=False)
    band: dict | None = None  # the best design's band (simulator.design_band), if made

    @property
    def meets(self) -> bool:
        return bool(self.best["meets"])

    def missed(self) -> list[str]:
        return [p["target"] for p in self.best["predicted"] if not p["meets"]] + [
            f"{k} <= {v:g}"
            for k, v in self.spec.limits.items()
            if self.best["trust"][k.removeprefix("max_")]["exceeds_limit"]
        ]

    def to_dict(self) -> dict:
        return {
            "best": self.best,
            "candidates": self.candidates,
            "verified": self.verified,
            "meets": self.meets,
            "missed": self.missed(),
            "evaluations": self.evaluations,
            "took_s": round(self.took_s, 2),
            "targets": [t.to_dict() for t in self.spec.targets],
            "limits": self.spec.limits,
            # the best design's band over the tolerances (simulator.design_band), added by
            # `softbend design` unless --no-band
            "band": self.band,
        }


def describe(pred: dict, spec: TargetSpec, label: str = "") -> dict:
    """A design's summary as the JSON's best/candidates give it."""
    from simulator import Design

    predicted = []
    for t, v in zip(spec.targets, pred["values"]):
        predicted.append(
            {
                "quantity": t.quantity,
                "at_kPa": t.at_kPa,
                "station": t.station if t.quantity == "angle_deg" else None,
                "fixture": t.fixture,
                "value": v,
                "meets": t.meets(v),
                "miss": float(t.residual(v)) if v is not None else None,
                "margin": t.margin(v),  # > 0: meets by that much, in the quantity's unit
                "target": t.describe(),
            }
        )
    d = Design.from_dict(pred["design"]).to_dict()
    return {
        "choice": label,
        "design": d,
        "predicted": predicted,
        "meets": meets_all(pred, spec.targets, spec.limits),
        "trust": trust_report(pred.get("max_stretch"), pred.get("max_beam_strain"), spec.limits),
        "converged": pred.get("converged"),
        "reason": pred.get("reason") or pred.get("error"),
        "limit_kPa": pred.get("limit_kPa"),
        "stations": pred.get("stations"),
    }


def _runner(workers: int, dask):
    """run(fn, jobs, done) -> results in the jobs' order, over local spawned workers, Dask
    or this process; done(i, result) is called as each finishes (progress)."""
    if dask is not None:
        from distributed import Client, as_completed

        client = Client(dask, timeout="10s") if isinstance(dask, str) else dask

        def run(fn, jobs, done):
            futs = [client.submit(fn, *a, pure=False) for a in jobs]
            index = {f.key: i for i, f in enumerate(futs)}
            out = [None] * len(jobs)
            for f in as_completed(futs):
                i = index[f.key]
                out[i] = f.result()
                done(i, out[i])
            return out

        return run, (client.close if isinstance(dask, str) else (lambda: None))
    if workers <= 1:

        def run_here(fn, jobs, done):
            out = []
            for i, a in enumerate(jobs):
                out.append(fn(*a))
                done(i, out[-1])
            return out

        return run_here, (lambda: None)
    import concurrent.futures as cf

    from simulator.sweep import worker_pool

    pool = worker_pool(workers)

    def run_pool(fn, jobs, done):
        futs = {pool.submit(fn, *a): i for i, a in enumerate(jobs)}
        out = [None] * len(jobs)
        for f in cf.as_completed(futs):
            i = futs[f]
            out[i] = f.result()
            done(i, out[i])
        return out

    return run_pool, (lambda: pool.shutdown(wait=True))


def _refine(
    choice: Choice,
    vary: dict,
    seeds: list[tuple[list[float], dict]],
    targets,
    limits,
    max_evals: int,
) -> list[tuple[list[float], dict]]:
    """Gauss-Newton in the unit box of the continuous fields with a Broyden Jacobian, from
    the linear model through the seed points; runs in one worker, solves in sequence."""
    k = len(vary)
    pts = [(np.array(u, float), p) for u, p in seeds]
    good = [
        (u, p)
        for u, p in pts
        if "error" not in p and np.all(np.abs(residuals(p, targets, limits)) < MISS_CAP)
    ]
    if not good:
        return []
    res = [residuals(p, targets, limits) for _, p in good]
    # the linear model r(u) = r0 + J (u - u0) through the seeds (least squares, min norm)
    u0, r0 = good[0][0], res[0]
    if len(good) > 1:
        du = np.array([u - u0 for u, _ in good[1:]])
        dr = np.array([r - r0 for r in res[1:]])
        J = np.linalg.lstsq(du, dr, rcond=None)[0].T
    else:
        J = np.zeros((len(r0), k))
    cur = min(range(len(good)), key=lambda i: float(np.linalg.norm(res[i])))
    u_c, r_c = good[cur][0], res[cur]
    out = []
    for _ in range(max_evals):
        if np.all(np.abs(r_c) <= GOOD_ENOUGH):
            break
        if not np.any(J):
            break
        step = -np.linalg.lstsq(J, r_c, rcond=None)[0]
        u_new = np.clip(u_c + step, 0.0, 1.0)
        tried = [u for u, _ in pts] + [np.array(u) for u, _ in out]
        if min(float(np.max(np.abs(u_new - u))) for u in tried) < 1e-3:
            break  # the model points back to a design already solved: no progress left
        p = _safe_evaluate(choice.at(vary, u_new), targets, limits, choice.rotate_for)
        out.append((u_new.tolist(), p))
        r_new = residuals(p, targets, limits)
        if "error" in p or np.any(np.abs(r_new) >= MISS_CAP):
            # did not reach a target's pressure: try half the step once
            u_new = u_c + 0.5 * (u_new - u_c)
            p = _safe_evaluate(choice.at(vary, u_new), targets, limits, choice.rotate_for)
            out.append((u_new.tolist(), p))
            r_new = residuals(p, targets, limits)
            if "error" in p or np.any(np.abs(r_new) >= MISS_CAP):
                break
        d = u_new - u_c
        J = J + np.outer(r_new - r_c - J @ d, d) / max(float(d @ d), 1e-12)
        if np.linalg.norm(r_new) < np.linalg.norm(r_c):
            u_c, r_c = u_new, r_new
    return out


def _refine_task(choice, vary, seeds, targets, limits, max_evals):
    return _refine(choice, vary, seeds, targets, limits, max_evals)


def _interpolated(lo: dict, hi: dict, targets, limits) -> tuple[float, tuple]:
    """Where on the diagonal between the two screening ends the linear interpolation of the
    predictions is best, and its rank key (to choose which choices to refine)."""
    if "error" in lo or "error" in hi or any(v is None for v in lo["values"] + hi["values"]):
        one = lo if "error" not in lo and None not in lo["values"] else hi
        return (0.0 if one is lo else 1.0), rank_key(one, targets, limits)
    best = None
    for t in np.linspace(0.0, 1.0, 41):
        p = {
            "design": lo["design"],
            "values": [a + t * (b - a) for a, b in zip(lo["values"], hi["values"])],
            "max_stretch": lo["max_stretch"] + t * (hi["max_stretch"] - lo["max_stretch"]),
            "max_beam_strain": lo["max_beam_strain"]
            + t * (hi["max_beam_strain"] - lo["max_beam_strain"]),
        }
        key = rank_key(p, targets, limits)
        if best is None or key < best[1]:
            best = (float(t), key)
    return best


def design_search(
    spec: TargetSpec,
    *,
    workers: int = 2,
    dask=None,
    progress: Callable[[str], None] | None = None,
    refine_choices: int = REFINE_CHOICES,
    refine_evals: int = REFINE_EVALS,
) -> DesignSearch:
    """Search the designs the target file allows (module docstring); never raises for a
    design that cannot be solved (it ranks last), only for bad input."""
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    targets, limits, vary = spec.targets, spec.limits, spec.vary
    cs = choices(spec)
    k = len(vary)
    ends = [[0.0] * k, [1.0] * k] if k else [[]]
    jobs = [(c.at(vary, u), targets, limits, c.rotate_for) for c in cs for u in ends]
    say(f"screening {len(cs)} choice(s) x {len(ends)} point(s) = {len(jobs)} solves")
    run, close = _runner(workers, dask)
    log: list[dict] = []
    try:
        n_done = [0]

        def screened_one(i, p):
            n_done[0] += 1
            say(_line(n_done[0], cs[i // len(ends)].label, p, spec))

        screened = run(_safe_evaluate, jobs, screened_one)
        by_choice: dict[int, list[tuple[list[float], dict]]] = {}
        for idx, p in enumerate(screened):
            ci, ui = divmod(idx, len(ends))
            by_choice.setdefault(ci, []).append((ends[ui], p))
            log.append({"choice": cs[ci].label, "u": ends[ui], **p})
        if k:
            est = {
                ci: _interpolated(v[0][1], v[1][1], targets, limits) for ci, v in by_choice.items()
            }
            order = sorted(est, key=lambda ci: est[ci][1])[:refine_choices]
            say(
                f"refining {len(order)} choice(s) in {', '.join(vary)} "
                f"(at most {refine_evals} solves each)"
            )
            rjobs = []
            for ci in order:
                rjobs.append((cs[ci], vary, list(by_choice[ci]), targets, limits, refine_evals))

            def refined_one(i, pts):
                for _u, p in pts:
                    n_done[0] += 1
                    say(_line(n_done[0], cs[order[i]].label, p, spec))

            refined = run(_refine_task, rjobs, refined_one)
            for ci, pts in zip(order, refined):
                for u, p in pts:
                    by_choice[ci].append((u, p))
                    log.append({"choice": cs[ci].label, "u": u, **p})
    finally:
        close()
    scored = []
    for ci, pts in by_choice.items():
        for _u, p in pts:
            scored.append((rank_key(p, targets, limits), ci, p))
    scored.sort(key=lambda x: x[0])
    seen, cands = set(), []
    for _key, ci, p in scored:  # the best design of each choice, best first
        if ci in seen:
            continue
        seen.add(ci)
        cands.append(describe(p, spec, cs[ci].label))
        if len(cands) == MAX_CANDIDATES:
            break
    best = cands[0]
    say(f"verifying the best ({best['choice']}) from scratch on {VERIFY_STEP_KPA:g} kPa steps")
    try:
        verified = verify(best, spec)
    except Exception as exc:  # noqa: BLE001 - reported, and the command exits 1 on it
        verified = {"meets": False, "error": f"{type(exc).__name__}: {exc}"[:300]}
    return DesignSearch(spec, best, cands, verified, len(log) + 1, time.perf_counter() - t0, log)


def verify(best: dict, spec: TargetSpec) -> dict:
    """The best design solved again from scratch: from its Design TOML text, on another load
    path (every VERIFY_STEP_KPA, no limit tracing); what it predicts and how far that is
    from the search's prediction."""
    import tomllib

    from simulator import Design
    from simulator.fit import design_toml

    text = design_toml(best["design"])
    fields = Design.from_dict(tomllib.loads(text)["design"]).to_dict()
    for derived in ("l_mm", "w_mm", "l_over_w", "E_over_mu"):
        fields.pop(derived)
    p = evaluate(fields, spec.targets, spec.limits, step_kPa=VERIFY_STEP_KPA)
    again = describe(p, spec, best["choice"])
    diffs = [
        abs(a["value"] - b["value"])
        for a, b in zip(again["predicted"], best["predicted"])
        if a["value"] is not None and b["value"] is not None
    ]
    return {
        "meets": again["meets"],
        "predicted": again["predicted"],
        "trust": again["trust"],
        "max_abs_difference": max(diffs) if diffs else None,
        "load_path_kPa_step": VERIFY_STEP_KPA,
        "wall_s": round(p["wall_s"], 2),
    }


def _line(i: int, label: str, p: dict, spec: TargetSpec) -> str:
    vary = "".join(f" {k} {p['design'][k]:.4g}" for k in spec.vary)
    if "error" in p:
        return f"[{i}] {label}{vary}: failed: {p['error']}"
    vals = ", ".join("-" if v is None else f"{v:.3g}" for v in p["values"])
    ok = "meets" if meets_all(p, spec.targets, spec.limits) else "misses"
    return (
        f"[{i}] {label}{vary}: {vals} ({ok}; stretch {p['max_stretch']:.2f}, {p['wall_s']:.1f} s)"
    )


if __name__ == "__main__":  # pragma: no cover - a quick manual run
    from simulator.targets import read_target_file

    out = design_search(read_target_file(sys.argv[1]), progress=lambda m: print(m, file=sys.stderr))
    print(out.to_dict()["best"])
