"""The study report's numbers: runs grouped by design and specimen, with spread on both sides.

    from rig.report.study import study_groups
    groups = study_groups(runs, bands={design_key: BandResult.to_dict()})
    groups[0].to_dict()   # the `groups` entry of `softbend report --json`

Definitions (also printed on the page, STUDY_DEFINITIONS):
- a cycle of a ramp run is its steps of one `cycle` number (steps.csv); its loading branch
  the `up` steps, its unloading branch the `down` steps plus its peak (the top of the
  loading branch, where unloading starts); a cycle that starts above the run's first
  setpoint takes the previous cycle's last step as its start.
- first cycle: cycle 0 of a run, unless the run's specimen was preconditioned before it
  (a `precondition` run of the same specimen earlier in the set, or precondition steps in
  the run itself): the virgin or rested rubber's cycle (Mullins). Every other cycle of a
  run is conditioned. Precondition runs and steps are not test cycles.
- the branches of a design: per specimen, the mean over its conditioned cycles at each
  setpoint and branch; then the mean and the sample s.d. (n - 1) of those means across
  specimens (n = specimens). A statistic with too few data is None and says why.
- hysteresis per cycle: the loop's area, the integral of (unloading - loading) over the
  pressure by the trapezoid rule on the setpoints both branches share (deg kPa); and the
  mean gap, the mean of (unloading - loading) over the shared setpoints strictly between
  the cycle's start and its peak (deg). Mean, s.d. and n over the conditioned cycles of
  the design's specimens.
- first-cycle softening: per specimen, the conditioned cycles' mean loading angle at the
  top setpoint minus its first cycles' (deg and % of the first's); mean and s.d. across
  specimens.
- repeatability: a one-way random-effects analysis of variance of the conditioned cycles'
  loading angle at the reference pressure (25 kPa, else the highest shared setpoint), the
  specimens as groups: within-specimen variance = the pooled mean square within (MSW),
  between-specimen variance = max(0, (MSB - MSW) / n0), n0 = (N - sum n_i^2 / N) / (k - 1)
  (k specimens, N cycles); both as s.d. with k and N.
- blocking force: the up steps of block runs, per specimen the mean at each setpoint; mean
  and sample s.d. across specimens.
- inside the band: the design's mean loading angle (and mean force) at every setpoint
  above 0 kPa lies within the prediction band's 5-95 % (simulator/band.py, interpolated
  linearly between its pressures); where it does not, by how much (deg, and % of the
  band's width there) and where.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from rig.report import analysis as A
from rig.report.load import Run

REFERENCE_KPA = 25.0  # the paper's comparisons (Figures 8-10) are at 25 kPa
SP_DIGITS = 3  # setpoints are grouped rounded to this many decimals
DESIGN_KEYS = ("L_mm", "R_mm", "m", "n", "T_mm", "b_mm", "t_mm", "g_mm", "mu_MPa", "E_MPa")
DESIGN_KEYS += ("nu", "layout")


# --------------------------------------------------------------------------- plain statistics


def mean_sd(values) -> dict:
    """{mean, sd, n}: the mean and the sample s.d. (n - 1); sd None below 2 values, mean
    None for none, with `why`."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    out: dict = {"mean": None, "sd": None, "n": len(v)}
    if not v:
        out["why"] = "no data"
        return out
    out["mean"] = round(float(np.mean(v)), 5)
    if len(v) < 2:
        out["why"] = "one value: no s.d. of one"
    else:
        out["sd"] = round(float(np.std(v, ddof=1)), 5)
    return out


def variance_components(groups: list[list[float]]) -> dict:
    """One-way random-effects ANOVA (groups = specimens, values = cycles): the within- and
    between-group s.d. with the numbers they rest on. None where the data are too few."""
    gs = [[float(x) for x in g if x is not None and math.isfinite(float(x))] for g in groups]
    gs = [g for g in gs if g]
    k = len(gs)
    N = sum(len(g) for g in gs)
    out: dict = {"within_sd_deg": None, "between_sd_deg": None, "specimens": k, "cycles": N}
    why = []
    if N - k < 1:
        why.append("within: no specimen with two cycles")
    else:
        ssw = sum(float(np.sum((np.array(g) - np.mean(g)) ** 2)) for g in gs)
        msw = ssw / (N - k)
        out["within_sd_deg"] = round(math.sqrt(msw), 5)
    if k < 2:
        why.append("between: fewer than two specimens")
    elif out["within_sd_deg"] is not None or all(len(g) == 1 for g in gs):
        grand = float(np.mean([x for g in gs for x in g]))
        msb = sum(len(g) * (float(np.mean(g)) - grand) ** 2 for g in gs) / (k - 1)
        msw = out["within_sd_deg"] ** 2 if out["within_sd_deg"] is not None else 0.0
        n0 = (N - sum(len(g) ** 2 for g in gs) / N) / (k - 1)
        out["between_sd_deg"] = round(math.sqrt(max(0.0, (msb - msw) / n0)), 5)
        if out["within_sd_deg"] is None:
            why.append("between: one cycle per specimen, so it includes the within part")
    if why:
        out["why"] = "; ".join(why)
    return out


# --------------------------------------------------------------------------- cycles


@dataclass
class Cycle:
    run_id: str
    specimen: str
    cycle: int
    first: bool  # the run's first cycle of an unconditioned specimen
    up: dict[float, float]  # setpoint -> angle (loading branch, with its start)
    down: dict[float, float]  # setpoint -> angle (unloading branch, with the peak)
    measured_up: set = field(default_factory=set)  # setpoints measured on each branch
    measured_down: set = field(default_factory=set)

    @property
    def peak_kPa(self) -> float | None:
        return max(self.up) if self.up else None

    def loop_area(self) -> float | None:
        common = sorted(set(self.up) & set(self.down))
        if len(common) < 2:
            return None
        gap = [self.down[p] - self.up[p] for p in common]
        return float(np.trapezoid(gap, common))

    def mean_gap(self) -> float | None:
        if not self.up:
            return None
        lo, hi = min(self.up), max(self.up)
        inner = sorted(p for p in set(self.measured_up) & set(self.measured_down) if lo < p < hi)
        if not inner:
            return None
        return float(np.mean([self.down[p] - self.up[p] for p in inner]))


def specimen_of(run: Run) -> str:
    meta = run.manifest.get("meta") or {}
    for v in (
        meta.get("specimen_id"),
        (run.manifest.get("campaign") or {}).get("specimen"),
        (run.manifest.get("specimen") or {}).get("lab_specimen_id"),
    ):
        if v:
            return str(v)
    return f"run {run.run_id}"  # no specimen recorded: each run its own


def design_key(design: dict) -> str:
    core = {k: design.get(k) for k in DESIGN_KEYS if k in design}
    for k, v in core.items():
        if isinstance(v, float):
            core[k] = round(v, 6)
    blob = json.dumps(core, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def _started(run: Run) -> str:
    return str(run.manifest.get("started_utc") or "")


def run_cycles(run: Run, conditioned_before: bool) -> list[Cycle]:
    """The cycles of a ramp run (test steps with a valid angle), each with its branches."""
    valid = A.valid_angle_steps(run)
    pre_in_run = bool(len(run.steps)) and (A._phase(run.steps) == "precondition").any()
    if not len(valid) or "cycle" not in valid:
        return []
    v = valid.copy()
    v["sp"] = v["setpoint_kPa"].astype(float).round(SP_DIGITS)
    v["cycle"] = pd.to_numeric(v["cycle"], errors="coerce").fillna(0).astype(int)
    out: list[Cycle] = []
    prev_last: tuple[float, float] | None = None
    first_cycle = int(v["cycle"].min())
    for c, g in v.groupby("cycle", sort=True):
        g = g.sort_values("step") if "step" in g else g
        up = g[g["direction"] == "up"].groupby("sp")["angle_deg"].mean().to_dict()
        down = g[g["direction"] == "down"].groupby("sp")["angle_deg"].mean().to_dict()
        mu, md = set(up), set(down)
        if up:
            peak = max(up)
            down.setdefault(peak, up[peak])
            if prev_last is not None and prev_last[0] < min(up):
                up.setdefault(prev_last[0], prev_last[1])
        last = g.iloc[-1]
        prev_last = (float(last["sp"]), float(last["angle_deg"]))
        first = c == first_cycle and not (conditioned_before or pre_in_run)
        out.append(Cycle(run.run_id, specimen_of(run), int(c), first, up, down, mu, md))
    return out


# --------------------------------------------------------------------------- groups


@dataclass
class Group:
    key: str
    design: dict
    label: str
    specimens: list[str]
    runs: list[str]
    cycles: list[Cycle]
    force: dict[str, dict[float, float]]  # specimen -> setpoint -> mean force (block runs)
    virtual: bool
    band: dict | None = None  # a simulator.band BandResult.to_dict() for the design
    band_note: str | None = None

    # -- the branches ---------------------------------------------------------------------
    def conditioned(self) -> list[Cycle]:
        return [c for c in self.cycles if not c.first]

    def first_cycles(self) -> list[Cycle]:
        return [c for c in self.cycles if c.first]

    def specimen_branch(self, specimen: str, branch: str, first: bool = False) -> dict:
        """setpoint -> mean angle over the specimen's (first or conditioned) cycles."""
        cs = [c for c in self.cycles if c.specimen == specimen and c.first == first]
        acc: dict[float, list[float]] = {}
        for c in cs:
            for p, a in (c.up if branch == "up" else c.down).items():
                acc.setdefault(p, []).append(a)
        return {p: float(np.mean(v)) for p, v in sorted(acc.items())}

    def branch_rows(self, branch: str = "up", first: bool = False) -> list[dict]:
        """[{pressure_kPa, mean, sd, n}] across specimens (each specimen's mean first)."""
        per = [self.specimen_branch(s, branch, first) for s in self.specimens]
        sps = sorted({p for d in per for p in d})
        rows = []
        for p in sps:
            ms = mean_sd([d[p] for d in per if p in d])
            rows.append({"pressure_kPa": p, **ms})
        return rows

    # -- hysteresis, softening, repeatability ---------------------------------------------
    def hysteresis(self) -> dict:
        cs = self.conditioned()
        return {
            "mean_gap_deg": mean_sd([c.mean_gap() for c in cs]),
            "loop_area_deg_kPa": mean_sd([c.loop_area() for c in cs]),
            "per_cycle": [
                {
                    "run_id": c.run_id,
                    "specimen": c.specimen,
                    "cycle": c.cycle,
                    "first": c.first,
                    "mean_gap_deg": _r(c.mean_gap()),
                    "loop_area_deg_kPa": _r(c.loop_area()),
                }
                for c in self.cycles
            ],
        }

    def first_cycle_softening(self) -> dict:
        deg, pct = [], []
        for s in self.specimens:
            first = self.specimen_branch(s, "up", first=True)
            cond = self.specimen_branch(s, "up", first=False)
            common = set(first) & set(cond)
            if not common:
                continue
            top = max(common)
            d = cond[top] - first[top]
            deg.append(d)
            pct.append(100.0 * d / first[top] if first[top] else math.nan)
        return {"deg": mean_sd(deg), "pct": mean_sd(pct), "specimens": len(deg)}

    def reference_kPa(self) -> float | None:
        shared = None
        for s in self.specimens:
            sp = set(self.specimen_branch(s, "up"))
            shared = sp if shared is None else shared & sp
        if not shared:
            return None
        return REFERENCE_KPA if REFERENCE_KPA in shared else max(shared)

    def repeatability(self) -> dict:
        ref = self.reference_kPa()
        if ref is None:
            return {
                "within_sd_deg": None,
                "between_sd_deg": None,
                "pressure_kPa": None,
                "why": "no conditioned cycles at a setpoint every specimen reached",
            }
        groups = [
            [c.up[ref] for c in self.conditioned() if c.specimen == s and ref in c.up]
            for s in self.specimens
        ]
        return {"pressure_kPa": ref, **variance_components(groups)}

    def force_rows(self) -> list[dict]:
        sps = sorted({p for d in self.force.values() for p in d})
        return [
            {"pressure_kPa": p, **mean_sd([d[p] for d in self.force.values() if p in d])}
            for p in sps
        ]

    # -- the band -------------------------------------------------------------------------
    def band_check(self, quantity: str = "angle") -> dict | None:
        """Whether the design's mean lies inside the band (5-95 %) at each setpoint > 0."""
        if not self.band:
            return None
        rows = self.band.get("band" if quantity == "angle" else "force_band") or []
        if not rows:
            return None
        measured = self.branch_rows("up") if quantity == "angle" else self.force_rows()
        return check_inside(measured, rows, quantity)

    def to_dict(self) -> dict:
        angle = self.branch_rows("up")
        check = self.band_check("angle")
        fcheck = self.band_check("force")
        hyst = self.hysteresis()
        rep = self.repeatability()
        return {
            "design": self.design,
            "design_label": self.label,
            "design_key": self.key,
            "virtual": self.virtual,
            "specimens": self.specimens,
            "runs": self.runs,
            "cycles": len(self.conditioned()),
            "first_cycles": len(self.first_cycles()),
            "angle": angle,
            "angle_unloading": self.branch_rows("down"),
            "angle_first_cycle": self.branch_rows("up", first=True),
            "band": (self.band or {}).get("band"),
            "band_method": (self.band or {}).get("method"),
            "band_note": self.band_note,
            "inside_band": None if check is None else check["inside"],
            "band_check": check,
            "hysteresis_deg": hyst["mean_gap_deg"],
            "hysteresis_area_deg_kPa": hyst["loop_area_deg_kPa"],
            "hysteresis_per_cycle": hyst["per_cycle"],
            "first_cycle_softening": self.first_cycle_softening(),
            "repeatability": rep,
            "force": self.force_rows(),
            "force_band": (self.band or {}).get("force_band"),
            "force_inside_band": None if fcheck is None else fcheck["inside"],
            "force_band_check": fcheck,
        }


def _r(x, digits: int = 5):
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


def check_inside(measured: list[dict], band_rows: list[dict], quantity: str = "angle") -> dict:
    """The measured means against the band's 5-95 % at each measured pressure > 0 within the
    band's pressures (linear interpolation between them)."""
    bp = np.array([r["pressure_kPa"] for r in band_rows], float)
    lo = np.array([r["p05"] for r in band_rows], float)
    hi = np.array([r["p95"] for r in band_rows], float)
    unit = "deg" if quantity == "angle" else "N"
    outside, checked = [], 0
    for m in measured:
        p, mean = m["pressure_kPa"], m.get("mean")
        if mean is None or p <= 0 or p < bp.min() - 1e-9 or p > bp.max() + 1e-9:
            continue
        checked += 1
        a, b = float(np.interp(p, bp, lo)), float(np.interp(p, bp, hi))
        if a <= mean <= b:
            continue
        by = mean - b if mean > b else mean - a
        width = b - a
        outside.append(
            {
                "pressure_kPa": p,
                "mean": mean,
                "p05": round(a, 5),
                "p95": round(b, 5),
                f"by_{unit}": round(by, 5),
                "by_pct_of_width": round(100.0 * by / width, 1) if width > 0 else None,
                "side": "above" if by > 0 else "below",
            }
        )
    worst = max(outside, key=lambda o: abs(o[f"by_{unit}"]), default=None)
    return {
        "inside": None if checked == 0 else not outside,
        "checked": checked,
        "outside": outside,
        "worst": worst,
        "reason": likely_reason(worst, quantity) if worst else None,
    }


def likely_reason(worst: dict, quantity: str) -> str:
    """The likely reason where one is known (a heuristic, said so on the page)."""
    if quantity == "force":
        return (
            "the blocking fixture: the band assumes the pinned tip (simulator/blocking.py), "
            "a rig's fixture may hold the tip otherwise"
        )
    if worst["side"] == "above":
        return (
            "softer than every specimen within the tolerances: the rubber's Mullins softening, "
            "creep and play, which the elastic model leaves out, bend a conditioned specimen "
            "further; at 70A and 25 kPa also the strains beyond the linear elastic range"
        )
    return (
        "stiffer than every specimen within the tolerances: a harder rubber batch or thicker "
        "beams than the tolerances allow, the pressure reading (valve monitor +/-9 kPa "
        "without a calibrator), or the model's calibrated beam width b"
    )


def has_specimen(run: Run) -> bool:
    return not specimen_of(run).startswith("run ")


def wants_study(runs: list[Run]) -> bool:
    """The study section without being asked: runs that name their specimens, and a design
    with two specimens or a specimen with two ramp runs (a repeat to compare)."""
    specimens: dict[str, set] = {}
    ramps: dict[str, int] = {}
    for run in runs:
        if not has_specimen(run) or A.is_precondition_run(run):
            continue
        key = design_key({k: v for k, v in run.design.items() if k in DESIGN_KEYS})
        specimens.setdefault(key, set()).add(specimen_of(run))
        if run.manifest.get("kind") != "block":
            ramps[specimen_of(run)] = ramps.get(specimen_of(run), 0) + 1
    return any(len(v) > 1 for v in specimens.values()) or any(n > 1 for n in ramps.values())


def block_forces(run: Run) -> dict[float, float]:
    """setpoint -> mean force_N of a block run's loading (up) test steps."""
    s = A.statistics_steps(run)
    s = s[s["force_N"].notna() & (s["direction"] == "up")]
    if not len(s):
        return {}
    sp = s["setpoint_kPa"].astype(float).round(SP_DIGITS)
    return {float(p): float(v) for p, v in s.groupby(sp)["force_N"].mean().items()}


def study_groups(runs: list[Run], bands: dict | None = None) -> list[Group]:
    """The runs grouped by design (the manifest's design, Design fields) and specimen."""
    bands = bands or {}
    ordered = sorted(runs, key=_started)
    preconditioned: set[str] = set()
    by_design: dict[str, dict] = {}
    for run in ordered:
        spec = specimen_of(run)
        design = {k: v for k, v in run.design.items() if k in DESIGN_KEYS}
        key = design_key(design)
        g = by_design.setdefault(
            key,
            {"design": design, "specimens": [], "runs": [], "cycles": [], "force": {}, "v": []},
        )
        g["v"].append(A.is_virtual(run))
        if A.is_precondition_run(run):
            preconditioned.add(spec)
            continue
        kind = run.manifest.get("kind")
        if spec not in g["specimens"]:
            g["specimens"].append(spec)
        g["runs"].append(run.run_id)
        if kind == "block":
            prev = g["force"].setdefault(spec, {})
            for p, val in block_forces(run).items():  # several block runs: their mean
                prev.setdefault(p, []).append(val)
            continue
        g["cycles"].extend(run_cycles(run, conditioned_before=spec in preconditioned))
    out = []
    for key, g in by_design.items():
        if not g["runs"]:
            continue
        force = {s: {p: float(np.mean(v)) for p, v in d.items()} for s, d in g["force"].items()}
        band = bands.get(key)
        out.append(
            Group(
                key=key,
                design=g["design"],
                label=A.design_label(g["design"]),
                specimens=g["specimens"],
                runs=g["runs"],
                cycles=g["cycles"],
                force=force,
                virtual=any(g["v"]),
                band=band if isinstance(band, dict) else None,
                band_note=band if isinstance(band, str) else None,
            )
        )
    out.sort(key=lambda g: (g.design.get("n") or 0, g.design.get("E_MPa") or 0))
    return out


def comparisons(groups: list[Group], at_kPa: float = REFERENCE_KPA) -> dict:
    """The paper's comparisons: angle at `at_kPa` against hardness (designs that differ only
    in E) and against n (only in n), measured mean +/- s.d. beside the band."""

    def point(g: Group) -> dict:
        row = next((r for r in g.branch_rows("up") if abs(r["pressure_kPa"] - at_kPa) < 1e-6), {})
        b = next(
            (r for r in (g.band or {}).get("band") or [] if abs(r["pressure_kPa"] - at_kPa) < 1e-6),
            None,
        )
        return {
            "design_label": g.label,
            "n": g.design.get("n"),
            "E_MPa": g.design.get("E_MPa"),
            "hardness": A.hardness_label(g.design),
            "measured": {k: row.get(k) for k in ("mean", "sd", "n")} if row else None,
            "band": b,
        }

    def family(vary: str) -> list[dict]:
        fam: dict[str, list[Group]] = {}
        for g in groups:
            rest = {k: v for k, v in g.design.items() if k != vary}
            fam.setdefault(json.dumps(rest, sort_keys=True, default=str), []).append(g)
        best = max(fam.values(), key=len, default=[])
        if len(best) < 2:
            return []
        return [point(g) for g in sorted(best, key=lambda g: g.design.get(vary) or 0)]

    return {"pressure_kPa": at_kPa, "hardness": family("E_MPa"), "n": family("n")}
