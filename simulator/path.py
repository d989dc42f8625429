"""The public solve `solve_path` (angle versus pressure); the blocking force is blocking.py's."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from simulator import mechanics as mech
from simulator.design import Design
from simulator.geometry import Model, build_model
from simulator.solver import Problem, State, continuation, pressure_targets
from simulator.volume import trace_limit as trace

DEFAULT_NSUB = 1
DEFAULT_TUBE_NODES = "junctions"
# consecutive failed pressure steps after which volume control takes over (the step is
# then 0.35^2 = 12 % of what failed first: halving further costs Newton iterations that
# near a limit point buy nothing)
HANDOVER_FAILURES = 2


@dataclass
class PathPoint:
    pressure_kPa: float
    angle_deg: float  # top cap relative to bottom: arccos(e_z . R_c e_z)
    tip_mm: tuple[float, float, float]  # top cap centre
    volume_mm3: float  # chamber volume (tube + caps)
    max_stretch: float  # largest principal in-plane stretch of the tube rubber
    max_beam_strain: float  # largest fibre strain of the cells (axial + bending)

    def to_dict(self) -> dict:
        return {
            "pressure_kPa": self.pressure_kPa,
            "angle_deg": self.angle_deg,
            "tip_mm": list(self.tip_mm),
            "volume_mm3": self.volume_mm3,
            "max_stretch": self.max_stretch,
            "max_beam_strain": self.max_beam_strain,
        }


@dataclass
class PathResult:
    design: Design
    points: list[PathPoint]
    converged: bool
    last_converged_kPa: float
    reason: str | None
    dofs: int
    wall_s: float
    newton_iterations: int
    steps: int = 0
    mesh: dict = field(default_factory=dict)
    model: Model | None = field(default=None, repr=False)
    positions: list[np.ndarray] = field(default_factory=list, repr=False)
    # a limit point traced by volume control (solve_path(trace_limit=True), the default):
    limit_kPa: float | None = None  # the maximum pressure: no equilibrium above it
    post_limit: list[PathPoint] = field(default_factory=list)  # the branch past it

    def centerline_mm(self, i: int) -> np.ndarray:
        """(n + 1, 3) deformed centreline at point i: ring centroids at z = j l, then the tip."""
        m = self.model
        x = self.positions[i]
        pts = [x[lv].mean(axis=0) for lv in m.info["rings"]]
        pts.append(x[m.master])
        return np.array(pts)

    def to_dict(self) -> dict:
        return {
            "design": self.design.to_dict(),
            "points": [p.to_dict() for p in self.points],
            "converged": self.converged,
            "last_converged_kPa": self.last_converged_kPa,
            "reason": self.reason,
            "dofs": self.dofs,
            "wall_s": self.wall_s,
            "newton_iterations": self.newton_iterations,
            "steps": self.steps,
            "mesh": self.mesh,
            "limit_kPa": self.limit_kPa,
            "post_limit": [p.to_dict() for p in self.post_limit],
        }


def _rings(model: Model, design: Design) -> list[np.ndarray]:
    """Node groups of the full rings of bar ends (z = j l, j = 0..n-1)."""
    X = model.X
    nj = model.info["n_junction_nodes"]
    z = X[:nj, 2]
    rings = []
    for j in range(design.n):
        lv = np.flatnonzero(np.abs(z - j * design.l_mm) < 1e-6)
        rings.append(lv)
    return rings


def point_of(problem: Problem, s: State, pressure_kPa: float) -> PathPoint:
    m = problem.model
    c = m.master
    cosang = float(np.clip(s.R[c][2, 2], -1.0, 1.0))
    pts = [s.x[m.tris[:, i]] for i in range(3)]
    stretch = float(np.max(mech.membrane_stretch(*pts, problem.mem_p))) if len(m.tris) else 1.0
    bs = problem._beam_state(s)
    strain = float(np.max(mech.beam_strain(*bs, problem.beam_p))) if len(m.beams) else 0.0
    return PathPoint(
        pressure_kPa=float(pressure_kPa),
        angle_deg=math.degrees(math.acos(cosang)),
        tip_mm=tuple(float(v) for v in s.x[c]),
        volume_mm3=problem.volume(s),
        max_stretch=stretch,
        max_beam_strain=strain,
    )


def solve_path(
    design: Design,
    pressures_kPa: Iterable[float] = (0, 5, 10, 15, 20, 25, 30),
    progress: Callable[[float, float], None] | None = None,
    *,
    nsub: int = DEFAULT_NSUB,
    tube_nodes: str = DEFAULT_TUBE_NODES,
    trace_limit: bool = True,
) -> PathResult:
    """Inflate the actuator through the pressures (kPa) and report each converged point.

    `progress(pressure_kPa, angle_deg)` is called after every converged load step.
    Not converged is an answer: the points up to the last converged pressure, with
    `converged=False` and a `reason` (limit point or solver failure). Where pressure
    control stops, `trace_limit` continues under volume control (simulator/volume.py):
    pressures it then reaches are ordinary points; past a limit point `limit_kPa` is the
    maximum pressure and `post_limit` the branch beyond it (falling pressure)."""
    t0 = time.perf_counter()
    targets = pressure_targets(pressures_kPa)
    model = build_model(design, nsub=nsub, tube_nodes=tube_nodes)
    model.info["rings"] = _rings(model, design)
    problem = Problem(model)
    mesh = {"nsub": nsub, "tube_nodes": tube_nodes}
    res, _ = follow_path(
        problem, design, targets, progress, trace_limit=trace_limit, t0=t0, mesh=mesh
    )
    return res


def follow_path(
    problem: Problem,
    design: Design,
    targets: list[float],
    progress: Callable[[float, float], None] | None = None,
    *,
    trace_limit: bool = True,
    t0: float | None = None,
    mesh: dict | None = None,
) -> tuple[PathResult, dict | None]:
    """solve_path on a Problem already built (the sweep's warm start shares one along a
    chain of designs): (the PathResult, {pressure: State} of the targets when pressure
    control reached every one, else None). targets: pressure_targets' sorted pressures."""
    t0 = time.perf_counter() if t0 is None else t0
    model = problem.model

    def cb(load, s):
        if progress is not None:
            c = model.master
            progress(load, math.degrees(math.acos(float(np.clip(s.R[c][2, 2], -1, 1)))))

    run = continuation(
        problem,
        targets,
        progress=cb,
        dp0=min(5.0, max(targets[-1], 1e-9)),
        unit=" kPa",
        limit_check=not trace_limit,
        max_failures=HANDOVER_FAILURES if trace_limit else None,
    )
    states = list(run.states)
    converged, reason, last = run.converged, run.reason, float(run.last_load)
    iterations, steps = run.iterations, run.steps
    limit_kPa, post = None, []
    if not run.converged and trace_limit and run.last_state is not None:
        todo = [t for t in targets if t > run.last_load]
        tr = trace(problem, run.last_state, run.last_load, run.prev, todo, progress=cb)
        states += tr.reached
        iterations += tr.iterations
        steps += tr.steps
        last = max(last, tr.highest_load)
        if tr.converged:
            converged, reason = True, None
        elif tr.peak_load is not None:
            limit_kPa = tr.peak_load
            post = [point_of(problem, s, p) for p, s in tr.post]
            end = f", followed to {tr.last_load:.4g} kPa" if post else ""
            reason = (
                f"limit point: maximum pressure {tr.peak_load:.4g} kPa (chamber volume "
                f"{tr.peak_volume:.6g} mm3), passed under volume control{end}; no "
                "equilibrium above it (a pressure-controlled chamber bursts or snaps there)"
            )
        else:
            reason = (
                f"no converged equilibrium beyond {last:.4g} kPa under pressure control "
                f"({run.reason}), nor under volume control ({tr.message}); not a limit point"
            )
    points = [point_of(problem, s, p) for p, s in states]
    res = PathResult(
        design=design,
        points=points,
        converged=converged,
        last_converged_kPa=last,
        reason=reason,
        dofs=problem.nred,
        wall_s=time.perf_counter() - t0,
        newton_iterations=iterations,
        steps=steps,
        mesh={
            "nsub": DEFAULT_NSUB,
            "tube_nodes": DEFAULT_TUBE_NODES,
            **(mesh or {}),
            "nodes": model.n_nodes,
            "beam_elements": len(model.beams),
            "triangles": len(model.tris),
        },
        model=model,
        positions=[s.x.copy() for _, s in states],
        limit_kPa=limit_kPa,
        post_limit=post,
    )
    return res, (dict(run.states) if run.converged else None)
