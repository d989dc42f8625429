"""`softbend bench fit-coverage`: do the fit's 95 % intervals contain the truth?

The study: N virtual specimens, each the nominal design with the fitted fields drawn within
the manufacturing tolerances (rig.specimen.draw_specimen; `--all-fields` draws T, b, t and E
and fits only --params, the harder case of fields the fit is neither told nor fits), tested
with the rubber layer on (simulator.rubber.RubberLayer: Mullins softening, cyclic softening,
creep, play), each specimen's rubber drawn from its batch (specimen_rubber: RUBBER_SCATTER,
with --shape-scatter SHAPE_SCATTER too). Each specimen gets the default precondition plan,
then a ramp of --cycles cycles (the default ramp plan otherwise), written as one run folder
(phase column "precondition" then "test"), then `softbend fit`'s own reading of the run
(rig.commands.fit.observations_from_runs: the rubber law by default, --rubber elastic the
conditioned cycles) and simulator.fit_law.fit_specimen. Printed: how many intervals contain the
truth (coverage), the error of the value, the interval widths.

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

from simulator.rubber import DT_S, VALVE_TAU_S  # noqa: F401 (the twin's valve and time step)

STEP_S = 2.9  # a step's hold: 4 valve lags + the settle window + two frames (Plan.estimate)
# each specimen's rubber differs from the material's law by its batch (standard deviations,
# normal, truncated at 3 sigma; choices): the fit is told none of them. The creep's is the
# fit's own stated uncertainty (simulator.fit_law.CREEP_FRACTION_SD): that part of the
# coverage holds by construction; the Mullins softening and the play are fitted.
RUBBER_SCATTER = {"mullins_max": 0.02, "play_kPa": 0.05, "creep_fraction": 0.005}
# --shape-scatter: the law's shape differs too, by parameters the fit holds at the
# material's values without an uncertainty (a model-form error, to see what it costs)
SHAPE_SCATTER = {"mullins_width_kPa": 1.5, "creep_tau_s": 1.0, "cyclic_max": 0.01}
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
        "--rubber",
        choices=("law", "elastic"),
        default="law",
        help="the fit's model: the elastic path through the rubber law, fitted to the whole "
        "history (default), or the elastic model on the conditioned cycles",
    )
    p.add_argument(
        "--shape-scatter",
        action="store_true",
        help="the specimens' rubber law differs in shape too (Mullins width, creep time, "
        "cyclic softening), which the fit holds at the material's values: a model-form error",
    )
    p.add_argument(
        "--coarse",
        action="store_true",
        help="a coarse actuator (m 8, n 4) instead of the prototype: for tests, fast",
    )


def specimen_rubber(seed: int, shape: bool = False):
    """The study's specimen's rubber: the material's law with its batch's scatter (and with
    shape, SHAPE_SCATTER's too, from a stream of its own)."""
    import dataclasses

    from rig.specimen import RubberParams

    nominal = RubberParams()
    moved = {}
    for stream, scatter in ((7, RUBBER_SCATTER), (8, SHAPE_SCATTER if shape else {})):
        rng = np.random.default_rng([seed, stream])  # its own: the design draw unchanged
        for k, sd in scatter.items():
            z = float(np.clip(rng.standard_normal(), -3.0, 3.0))
            moved[k] = max(0.0, float(getattr(nominal, k)) + sd * z)
    return dataclasses.replace(nominal, **moved)


def virtual_ramp_steps(angle_at, plans, seed: int = 0, rubber=None) -> list[dict]:
    """steps.csv rows of plans [(phase, Plan), ...] run one after the other on a specimen
    whose elastic angle is angle_at(kPa), through the rubber layer (simulated time; rubber:
    its RubberParams, default the material's)."""
    from rig.specimen import RubberLayer, RubberParams

    rng = np.random.default_rng(seed)
    layer = RubberLayer(rubber or RubberParams())
    p = 0.0
    t = 0.0
    rows: list[dict] = []
    cycle0 = 0
    for phase, plan in plans:
        for s in plan.steps():
            t_start = t
            for _ in range(int(round(STEP_S / DT_S))):
                p += (s.setpoint_kPa - p) * (1.0 - math.exp(-DT_S / VALVE_TAU_S))
                layer.step(p, DT_S)
                t += DT_S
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
                    "t_start_s": round(t_start, 4),
                    "t_end_s": round(t, 4),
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
    from simulator.fit import DEFAULT_BOUNDS
    from simulator.fit_law import fit_specimen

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
    rubber = specimen_rubber(task["seed"], task.get("shape", False))
    plans = [("precondition", pre), ("test", ramp)]
    rows = virtual_ramp_steps(angle_at, plans, task["seed"], rubber)
    with tempfile.TemporaryDirectory() as tmp:
        with RunWriter(tmp, "ramp", design=nominal.to_dict()) as w:
            for row in rows:
                w.step(row)
        obs, _, _ = observations_from_runs([w.path], rubber_law=task["model"] == "law")
    bounds = {k: DEFAULT_BOUNDS[k] for k in names}
    res = fit_specimen(nominal, obs, names, bounds, workers=1, max_evaluations=task["max_eval"])
    out = {"seed": task["seed"], "took_s": 0.0, "params": {}, "no_interval": res.no_interval}
    out["model"] = res.model
    out["rubber_truth"] = {k: getattr(rubber, k) for k in {**RUBBER_SCATTER, **SHAPE_SCATTER}}
    out["rubber_fit"] = {k: v["value"] for k, v in res.rubber.get("fitted", {}).items()}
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
    model: str = "law",
    shape: bool = False,
    max_evaluations: int = 20,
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
            "model": model,
            "shape": shape,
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
        "model": "elastic + rubber law" if model == "law" else "elastic",
        "rubber_scatter_sd": {**RUBBER_SCATTER, **(SHAPE_SCATTER if shape else {})},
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
        model=args.rubber,
        shape=args.shape_scatter,
        progress=lambda m: print(f"fit-coverage: {m}", file=sys.stderr, flush=True),
    )
    if not args.json:
        res = {k: v for k, v in res.items() if k != "results"}
    return res
