"""`softbend bench fit-coverage`: do the fit's 95 % intervals contain the truth?

The study: N virtual specimens, each the nominal design with the fitted fields drawn within
the manufacturing tolerances (rig.specimen.draw_specimen; `--all-fields` draws T, b, t and E
and fits only --params, the harder case of fields the fit is neither told nor fits), tested
with the rubber layer on (rig.specimen.RubberLayer: Mullins softening, cyclic softening,
creep, play). Each specimen gets the default precondition plan, then a ramp of --cycles
cycles (the default ramp plan otherwise), written as one run folder (phase column
"precondition" then "test"), then `softbend fit`'s own reading of the run
(rig.commands.fit.observations_from_runs) and simulator.fit.fit_design. Printed: how many
intervals contain the truth (coverage), the error of the value, the interval widths.

The virtual run here is stepped in simulated time, not on the wall clock (VirtualRig's
physics loop runs in real time: minutes a run): the same RubberLayer fed with the chamber
pressure, the valve as a first-order lag (VALVE_TAU_S), each step held STEP_S (the plan's
estimate per step), the angle the specimen's elastic FE path at the rubber's effective
pressure (as VirtualRig: linear interpolation of the solved path, PATH_STEP_KPA nodes)
plus vision noise ANGLE_NOISE_DEG; the calibrator's reading is the mean of a settle window
of readings with CALIBRATOR_NOISE_KPA each. These are choices of a plausible order, stated.
Each specimen's fit runs in a worker of the sweep's pool (--workers), one FE solve at a time.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time

import numpy as np

VALVE_TAU_S = 0.5  # the ITV2050's step response, first order (rig.virtual's order)
STEP_S = 2.9  # a step's hold: 4 valve lags + the settle window + two frames (Plan.estimate)
DT_S = 0.05  # the simulated rig's time step
ANGLE_NOISE_DEG = 0.1  # vision's scatter on a settled frame (a choice)
CALIBRATOR_NOISE_KPA = 0.03  # one calibrator reading (VirtualRig's calibrator_noise_kPa)
WINDOW_READINGS = 6  # readings in the settle window (0.3 s at 20 Hz)
PATH_STEP_KPA = 2.5  # the specimen's elastic path is solved at these nodes to 1.4 x the peak


def add_arguments(p) -> None:
    p.add_argument("--specimens", type=int, default=20, help="virtual specimens (default 20)")
    p.add_argument("--params", default="b_mm", help="fields to fit (default b_mm)")
    p.add_argument("--cycles", type=int, default=3, help="test cycles after the precondition")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=0, help="first specimen's seed (default 0)")
    p.add_argument(
        "--all-fields",
        action="store_true",
        help="draw T, b, t and E (default: only the fitted fields; the rest nominal)",
    )
    p.add_argument(
        "--coarse",
        action="store_true",
        help="a coarse actuator (m 8, n 4) instead of the prototype: for tests, fast",
    )


def virtual_ramp_steps(angle_at, plans, seed: int = 0) -> list[dict]:
    """steps.csv rows of plans [(phase, Plan), ...] run one after the other on a specimen
    whose elastic angle is angle_at(kPa), through the rubber layer (simulated time)."""
    from rig.specimen import RubberLayer, RubberParams

    rng = np.random.default_rng(seed)
    layer = RubberLayer(RubberParams())
    p = 0.0
    rows: list[dict] = []
    cycle0 = 0
    for phase, plan in plans:
        for s in plan.steps():
            for _ in range(int(round(STEP_S / DT_S))):
                p += (s.setpoint_kPa - p) * (1.0 - math.exp(-DT_S / VALVE_TAU_S))
                layer.step(p, DT_S)
            readings = p + rng.normal(0.0, CALIBRATOR_NOISE_KPA, WINDOW_READINGS)
            rows.append(
                {
                    "step": len(rows),
                    "cycle": cycle0 + s.cycle,
                    "direction": s.direction,
                    "setpoint_kPa": s.setpoint_kPa,
                    "calibrator_kPa": float(readings.mean()),
                    "calibrator_std_kPa": float(readings.std(ddof=1)),
                    "angle_deg": angle_at(layer.angle_pressure()) + rng.normal(0, ANGLE_NOISE_DEG),
                    "angle_ok": True,
                    "settled": True,
                    "phase": phase,
                }
            )
        cycle0 = rows[-1]["cycle"] + 1
    return rows


def one_specimen(task: dict) -> dict:
    """Draw, test and fit one virtual specimen (runs in a worker: plain data in and out)."""
    from rig.fit_runs import observations_from_runs
    from rig.plans import Plan
    from rig.runs import RunWriter
    from rig.specimen import draw_specimen
    from simulator import Design, solve_path
    from simulator.fit import DEFAULT_BOUNDS, fit_design

    t0 = time.perf_counter()
    nominal = Design.from_dict(task["nominal"])
    names = task["params"]
    drawn = draw_specimen(nominal, task["seed"])
    changes = {k: v for k, v in drawn.changes.items() if task["all_fields"] or k in names}
    specimen = nominal.replace(**changes)
    # the rubber's effective pressure runs up to about 1.25 x the peak (Mullins, creep)
    top = 1.4 * task["peak_kPa"]
    nodes = [i * PATH_STEP_KPA for i in range(int(math.ceil(top / PATH_STEP_KPA)) + 1)]
    path = solve_path(specimen, nodes)
    P = np.array([pt.pressure_kPa for pt in path.points])
    A = np.array([pt.angle_deg for pt in path.points])

    def angle_at(kPa):
        return float(np.interp(kPa, P, A))

    pre = Plan.defaults("precondition")
    ramp = Plan.defaults("ramp")
    ramp.cycles = task["cycles"]
    if task["peak_kPa"] != ramp.peak_kPa:  # a shorter study (tests): 5 steps to the peak
        for plan in (pre, ramp):
            plan.peak_kPa, plan.step_kPa = task["peak_kPa"], task["peak_kPa"] / 5
    rows = virtual_ramp_steps(angle_at, [("precondition", pre), ("test", ramp)], task["seed"])
    with tempfile.TemporaryDirectory() as tmp:
        with RunWriter(tmp, "ramp", design=nominal.to_dict()) as w:
            for row in rows:
                w.step(row)
        obs, _, _ = observations_from_runs([w.path])
    bounds = {k: DEFAULT_BOUNDS[k] for k in names}
    res = fit_design(nominal, obs, names, bounds, workers=1, max_evaluations=task["max_eval"])
    out = {"seed": task["seed"], "took_s": 0.0, "params": {}, "no_interval": res.no_interval}
    for k in names:
        fp = res.params[k]
        truth = float(getattr(specimen, k))
        ci = fp.ci95
        out["params"][k] = {
            "truth": truth,
            "value": fp.value,
            "ci95": list(ci) if ci else None,
            "covers": bool(ci and ci[0] <= truth <= ci[1]),
            "error_pct": 100.0 * (fp.value - truth) / truth,
            "why_not": fp.why_not,
            "sampling_half": fp.sampling_half,
            "discrepancy_half": fp.discrepancy_half,
            "view_shifts": fp.view_shifts,
        }
    out["lack_of_fit"] = res.lack_of_fit
    out["rms_deg"] = res.rms_deg
    out["evaluations"] = res.evaluations
    out["path_converged"] = bool(path.converged)
    out["took_s"] = time.perf_counter() - t0
    return out


def coverage_study(
    n: int = 20,
    params=("b_mm",),
    *,
    cycles: int = 3,
    workers: int = 2,
    seed: int = 0,
    all_fields: bool = False,
    coarse: bool = False,
    max_evaluations: int = 12,
    peak_kPa: float = 25.0,
    progress=None,
) -> dict:
    """The study (module docstring); returns the numbers `bench fit-coverage` prints."""
    from simulator import Design

    say = progress or (lambda msg: None)
    nominal = Design(m=8, n=4) if coarse else Design()
    tasks = [
        {
            "nominal": nominal.to_dict(),
            "params": list(params),
            "seed": seed + i,
            "cycles": cycles,
            "all_fields": all_fields,
            "max_eval": max_evaluations,
            "peak_kPa": peak_kPa,
        }
        for i in range(n)
    ]
    t0 = time.perf_counter()
    results: list[dict] = []

    def record(r: dict) -> None:
        results.append(r)
        bits = []
        for k, v in r["params"].items():
            ci = v["ci95"]
            bits.append(
                f"{k} truth {v['truth']:.4g} fit {v['value']:.4g} "
                + (f"[{ci[0]:.4g}, {ci[1]:.4g}]" if ci else f"(no interval: {v['why_not']})")
                + (" covers" if v["covers"] else " MISSES")
                + f" err {v['error_pct']:+.2f} %"
            )
        say(
            f"specimen {len(results)}/{n} (seed {r['seed']}, {r['took_s']:.0f} s): "
            + "; ".join(bits)
        )

    if workers > 1 and n > 1:
        import concurrent.futures as cf

        from simulator.sweep import worker_pool

        with worker_pool(min(workers, n)) as ex:
            for fut in cf.as_completed([ex.submit(one_specimen, t) for t in tasks]):
                record(fut.result())
    else:
        for t in tasks:
            record(one_specimen(t))
    results.sort(key=lambda r: r["seed"])
    summary: dict = {
        "specimens": n,
        "design": "coarse (m 8, n 4)" if coarse else "prototype (Design())",
        "params": list(params),
        "drawn": "T_mm, b_mm, t_mm, E_MPa" if all_fields else ", ".join(params),
        "cycles": cycles,
        "rubber_layer": True,
        "wall_s": round(time.perf_counter() - t0, 1),
        "workers": workers,
    }
    for k in params:
        rows = [r["params"][k] for r in results]
        errs = np.array([abs(v["error_pct"]) for v in rows])
        with_ci = [v for v in rows if v["ci95"]]
        widths = [100 * (v["ci95"][1] - v["ci95"][0]) / v["truth"] for v in with_ci]
        summary[k] = {
            "coverage": sum(v["covers"] for v in rows) / len(rows),
            "covered": sum(v["covers"] for v in rows),
            "with_interval": len(with_ci),
            "mean_abs_error_pct": float(errs.mean()),
            "max_abs_error_pct": float(errs.max()),
            "within_3pct": int(np.sum(errs <= 3.0)),
            "median_width_pct": float(np.median(widths)) if widths else None,
            "coverage_ci95": list(_wilson(sum(v["covers"] for v in rows), len(rows))),
        }
        # what fitting the first loading instead gives (the view the discrepancy term uses)
        first = [
            100 * (v["value"] + v["view_shifts"]["first loading"] - v["truth"]) / v["truth"]
            for v in rows
            if "first loading" in (v.get("view_shifts") or {})
        ]
        if first:
            summary[k]["first_loading_mean_abs_error_pct"] = float(np.mean(np.abs(first)))
            summary[k]["first_loading_max_abs_error_pct"] = float(np.max(np.abs(first)))
    summary["systematic_lack_of_fit"] = sum(
        bool(r["lack_of_fit"] and r["lack_of_fit"]["systematic"]) for r in results
    )
    summary["results"] = results
    return summary


def _wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k / n (the coverage's own uncertainty)."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def run(args) -> dict:
    from rig.errors import BadInput
    from simulator.fit import FITTABLE

    names = [s.strip() for s in args.params.split(",") if s.strip()]
    bad = [k for k in names if k not in FITTABLE]
    if bad or not names:
        raise BadInput(f"--params: fittable are {', '.join(FITTABLE)}, got {args.params!r}")
    if args.specimens < 1 or args.workers < 1 or args.cycles < 2:
        raise BadInput("--specimens and --workers must be >= 1, --cycles >= 2")
    res = coverage_study(
        args.specimens,
        names,
        cycles=args.cycles,
        workers=args.workers,
        seed=args.seed,
        all_fields=args.all_fields,
        coarse=args.coarse,
        progress=lambda m: print(f"fit-coverage: {m}", file=sys.stderr, flush=True),
    )
    if not args.json:
        res = {k: v for k, v in res.items() if k != "results"}
    return res
