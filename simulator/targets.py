"""What a design is asked to do: the target file of `softbend design`, and what a solve
predicts for each target (station angles, bend direction, blocking force, trust ranges).

    spec = read_target_file("target.toml")        # TargetError (a ValueError): one line
    spec.base, spec.hardness, spec.n_values, spec.vary, spec.layout, spec.targets, spec.limits
    station_angles(path_result, i) -> [{"s": 0.0, "angle_deg": 0.0}, ..., {"s": 1.0, ...}]
    trust_report(max_stretch, max_beam_strain, limits) -> {"stretch": {...}, ...}

The target file (TOML; every key optional but `[[target]]`):

    base = "fitted.toml"          # a Design TOML (relative to this file); default the prototype
    hardness = ["60A", "70A"]     # the Shore grades the lab can cast (default: the base's E)
    n = [6, 12]                   # cells along, lo..hi (or one whole number)
    layout = "half"               # "half" (default: the base's), "search", or a map FILE
    max_stretch = 4.0             # hard limits: a design past them does not meet the targets
    max_beam_strain = 0.5
    [vary]                        # continuous Design fields with their bounds
    b_mm = [1.2, 1.8]
    [[target]]
    quantity = "angle_deg"        # or "force_N" (with fixture), or "direction_deg"
    at_kPa = 20
    station = 0.5                 # angle_deg only: s in 0..1 from the fixed end (default 1, tip)
    value = 40                    # with tolerance; or min = ..., max = ... (one or both)
    tolerance = 1

"direction_deg" is the azimuth of the tip's sideways displacement (deg, counter-clockwise
from +x seen from the top, the Design's s direction): which way the actuator bends.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import tomllib
from dataclasses import dataclass, field

import numpy as np

QUANTITIES = ("angle_deg", "force_N", "direction_deg")
TOP_KEYS = {"base", "hardness", "n", "layout", "vary", "target", "max_stretch", "max_beam_strain"}
TARGET_KEYS = {"quantity", "at_kPa", "station", "fixture", "value", "tolerance", "min", "max"}
MAX_PRESSURE_KPA = 30.0  # the rig's safety limit (ARCHITECTURE.md): no target above it
# Design fields that may vary continuously (n, m, layout are discrete; E via hardness or here)
CONTINUOUS_FIELDS = ("T_mm", "b_mm", "t_mm", "g_mm", "E_MPa", "mu_MPa", "L_mm", "R_mm", "nu")

# The ranges the model can be trusted over. The materials' tested ranges are the paper's
# (Sect. 2): Ecoflex 0030 dog-bones stretched to 6 times their length, Hei-Cast 8400 to 5 %
# strain ("the largest stretch ratio reaches 5 %"; linear there). The doubt is
# simulator/README.md's own: at stretch 2.3 (70A, 25 kPa) it calls the rubber "far outside
# the linear elastic range the model assumes" (the ballooning the paper saw).
TRUST = {
    "stretch": {
        "tested_to": 6.0,
        "tested": "Ecoflex 0030 tested in uniaxial tension to stretch 6 (paper, Sect. 2)",
        "doubted_above": 2.3,
        "doubt": "simulator/README.md distrusts the membrane model at stretch 2.3 (ballooning)",
    },
    "beam_strain": {
        "tested_to": 0.05,
        "tested": "Hei-Cast 8400 tested to 5 % strain, linear there (paper, Sect. 2)",
        "doubted_above": 0.05,
        "doubt": "the cells are linear elastic in the model: beyond the tested 5 % that is a guess",
    },
}


class TargetError(ValueError):
    """A bad target file; the message is one line."""


@dataclass(frozen=True)
class Target:
    quantity: str
    at_kPa: float
    station: float | None = None  # angle_deg only; None = the tip (s = 1)
    fixture: str | None = None  # force_N only
    value: float | None = None
    tolerance: float | None = None
    min: float | None = None
    max: float | None = None

    @property
    def scale(self) -> float:
        """What one unit of miss is: the tolerance, or for min/max a 5 % share of the bound
        (at least 1 deg or 0.05 N): a choice, so that misses of targets add up."""
        if self.tolerance is not None:
            return self.tolerance
        bound = self.min if self.min is not None else self.max
        floor = 0.05 if self.quantity == "force_N" else 1.0
        return max(0.05 * abs(bound or 0.0), floor)

    def residual(self, predicted: float | None) -> float:
        """Signed miss in units of `scale`: |r| <= 1 meets a value target, r = 0 a min/max."""
        if predicted is None or not math.isfinite(predicted):
            return math.inf
        if self.value is not None:
            d = predicted - self.value
            if self.quantity == "direction_deg":
                d = (d + 180.0) % 360.0 - 180.0
            return d / self.scale
        if self.min is not None and predicted < self.min:
            return (predicted - self.min) / self.scale
        if self.max is not None and predicted > self.max:
            return (predicted - self.max) / self.scale
        return 0.0

    def margin(self, predicted: float | None) -> float | None:
        """By how much it meets (> 0) or misses (< 0), in the quantity's unit: the distance
        to the nearest edge of what is asked (value +/- tolerance, min, max)."""
        if predicted is None or not math.isfinite(predicted):
            return None
        if self.value is not None:
            d = predicted - self.value
            if self.quantity == "direction_deg":
                d = (d + 180.0) % 360.0 - 180.0
            return self.tolerance - abs(d)
        edges = []
        if self.min is not None:
            edges.append(predicted - self.min)
        if self.max is not None:
            edges.append(self.max - predicted)
        return min(edges)

    def meets(self, predicted: float | None) -> bool:
        r = self.residual(predicted)
        return abs(r) <= 1.0 if self.value is not None else r == 0.0

    def describe(self) -> str:
        where = ""
        if self.quantity == "angle_deg":
            where = " at the tip" if self.station is None else f" at station s = {self.station:g}"
        if self.quantity == "force_N":
            where = f" ({self.fixture} fixture)"
        if self.value is not None:
            want = f"{self.value:g} +/- {self.tolerance:g}"
        else:
            want = " and ".join(
                t for t in (self._b(">=", self.min), self._b("<=", self.max)) if t is not None
            )
        return f"{self.quantity}{where} at {self.at_kPa:g} kPa {want}"

    @staticmethod
    def _b(op, v):
        return None if v is None else f"{op} {v:g}"

    def to_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


@dataclass
class TargetSpec:
    base: dict  # Design fields of the base design (Design.to_dict without the derived ones)
    hardness: list[str] | None  # None: the base's E (unless E_MPa is in vary)
    n_values: list[int]
    vary: dict[str, tuple[float, float]]
    layout: str | tuple[str, ...]  # "search", a named layout or a map
    targets: list[Target]
    limits: dict[str, float] = field(default_factory=dict)  # max_stretch, max_beam_strain
    source: str | None = None

    @property
    def pressures_kPa(self) -> list[float]:
        return sorted({t.at_kPa for t in self.targets})

    @property
    def fixtures(self) -> list[str]:
        return sorted({t.fixture for t in self.targets if t.quantity == "force_N"})

    def to_dict(self) -> dict:
        return {
            "base": self.base,
            "hardness": self.hardness,
            "n": self.n_values,
            "vary": {k: list(v) for k, v in self.vary.items()},
            "layout": self.layout if isinstance(self.layout, str) else list(self.layout),
            "targets": [t.to_dict() for t in self.targets],
            "limits": self.limits,
            "source": self.source,
        }


def _num(where: str, v, *, positive=False) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise TargetError(f"{where} must be a number, got {v!r}")
    if positive and v <= 0:
        raise TargetError(f"{where} must be positive, got {v!r}")
    return float(v)


def _target(i: int, t) -> Target:
    where = f"[[target]] {i + 1}"
    if not isinstance(t, dict):
        raise TargetError(f"{where} must be a table")
    unknown = sorted(set(t) - TARGET_KEYS)
    if unknown:
        raise TargetError(f"{where}: unknown key(s) {', '.join(unknown)}")
    q = t.get("quantity")
    if q not in QUANTITIES:
        raise TargetError(f"{where}: quantity must be one of {', '.join(QUANTITIES)}, got {q!r}")
    if "at_kPa" not in t:
        raise TargetError(f"{where}: at_kPa (the pressure, kPa) is missing")
    p = _num(f"{where} at_kPa", t["at_kPa"], positive=True)
    if p > MAX_PRESSURE_KPA:
        raise TargetError(f"{where}: at_kPa = {p:g} is above the {MAX_PRESSURE_KPA:g} kPa limit")
    station = None
    if "station" in t:
        if q != "angle_deg":
            raise TargetError(f"{where}: station goes with quantity angle_deg only")
        station = _num(f"{where} station", t["station"])
        if not 0.0 <= station <= 1.0:
            raise TargetError(f"{where}: station must lie in 0..1 (0 the fixed end), got {station}")
    fixture = None
    if q == "force_N":
        from simulator.blocking import DEFAULT_FIXTURE, FIXTURES

        fixture = t.get("fixture", DEFAULT_FIXTURE)
        if fixture not in FIXTURES:
            raise TargetError(f"{where}: fixture must be one of {', '.join(FIXTURES)}")
    elif "fixture" in t:
        raise TargetError(f"{where}: fixture goes with quantity force_N only")
    vals = {k: _num(f"{where} {k}", t[k]) for k in ("value", "tolerance", "min", "max") if k in t}
    if "value" in vals:
        if "min" in vals or "max" in vals:
            raise TargetError(f"{where}: give value (with tolerance) or min/max, not both")
        if vals.get("tolerance", 0.0) <= 0:
            raise TargetError(f"{where}: value needs a positive tolerance")
    elif "min" not in vals and "max" not in vals:
        raise TargetError(f"{where}: give value with tolerance, or min, or max")
    elif "min" in vals and "max" in vals and vals["min"] > vals["max"]:
        raise TargetError(f"{where}: min {vals['min']:g} is above max {vals['max']:g}")
    elif "tolerance" in vals and vals["tolerance"] <= 0:
        raise TargetError(f"{where}: tolerance must be positive")
    return Target(quantity=q, at_kPa=p, station=station, fixture=fixture, **vals)


def parse_targets(data: dict, folder: pathlib.Path | None = None) -> TargetSpec:
    """The target file's content (already read as TOML) as a TargetSpec; TargetError if bad."""
    from simulator.design import NAMED_LAYOUTS, Design, DesignError, read_layout_file
    from simulator.materials import shore_to_E_MPa

    folder = pathlib.Path(folder or ".")
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise TargetError(
            f"unknown key(s) {', '.join(unknown)}; known: {', '.join(sorted(TOP_KEYS))}"
        )
    try:
        base = Design.from_toml(folder / data["base"]) if "base" in data else Design()
    except DesignError as exc:
        raise TargetError(f"base: {exc}") from None
    hardness = data.get("hardness")
    if hardness is not None:
        hardness = [hardness] if isinstance(hardness, str | int | float) else hardness
        if not isinstance(hardness, list) or not hardness:
            raise TargetError("hardness must be a Shore grade or a list of them, e.g. ['70A']")
        for h in hardness:
            try:
                shore_to_E_MPa(h)
            except ValueError as exc:
                raise TargetError(f"hardness: {exc}") from None
        hardness = [str(h) for h in hardness]
    n = data.get("n", base.n)
    if isinstance(n, int) and not isinstance(n, bool):
        n = [n, n]
    if (
        not isinstance(n, list)
        or len(n) != 2
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in n)
        or not 1 <= n[0] <= n[1]
    ):
        raise TargetError(f"n must be a whole number or [lo, hi] with 1 <= lo <= hi, got {n!r}")
    vary = {}
    raw = data.get("vary", {})
    if not isinstance(raw, dict):
        raise TargetError("[vary] must be a table of FIELD = [lo, hi]")
    for k, b in raw.items():
        if k not in CONTINUOUS_FIELDS:
            raise TargetError(
                f"[vary] {k}: not a continuous Design field ({', '.join(CONTINUOUS_FIELDS)})"
            )
        if k == "E_MPa" and hardness is not None:
            raise TargetError("[vary] E_MPa and hardness both set the modulus: give one")
        if not isinstance(b, list) or len(b) != 2:
            raise TargetError(f"[vary] {k} must be [lo, hi]")
        lo, hi = _num(f"[vary] {k} lo", b[0]), _num(f"[vary] {k} hi", b[1])
        if not lo < hi:
            raise TargetError(f"[vary] {k}: lo {lo:g} must be below hi {hi:g}")
        vary[k] = (lo, hi)
    layout = data.get("layout", base.layout)
    if isinstance(layout, str) and layout not in ("search", *NAMED_LAYOUTS):
        try:
            layout = read_layout_file(folder / layout)
        except DesignError as exc:
            raise TargetError(f"layout: {exc}") from None
        if n[0] != n[1] or len(layout) != n[0]:
            raise TargetError(f"layout file has {len(layout)} rows: n must be fixed at that")
    elif not isinstance(layout, str | tuple):
        raise TargetError('layout must be "half", "search" or a map FILE')
    limits = {
        k: _num(k, data[k], positive=True) for k in ("max_stretch", "max_beam_strain") if k in data
    }
    raw_t = data.get("target")
    if not isinstance(raw_t, list) or not raw_t:
        raise TargetError("no [[target]] table: say what the design must do")
    targets = [_target(i, t) for i, t in enumerate(raw_t)]
    base_fields = {
        k: v
        for k, v in base.to_dict().items()
        if k not in ("l_mm", "w_mm", "l_over_w", "E_over_mu")
    }
    spec = TargetSpec(
        base_fields, hardness, list(range(n[0], n[1] + 1)), vary, layout, targets, limits
    )
    _check_corners(spec)
    return spec


def _check_corners(spec: TargetSpec) -> None:
    """Every n with the bounds of [vary] must make a valid Design (else say which)."""
    from simulator.design import Design, DesignError

    for n in spec.n_values:
        for corner in ("lo", "hi"):
            f = {k: (b[0] if corner == "lo" else b[1]) for k, b in spec.vary.items()}
            d = {**spec.base, "n": n, **f}
            if not isinstance(spec.layout, str) or spec.layout == "search":
                d["layout"] = "half" if spec.layout == "search" else spec.layout
            try:
                Design.from_dict(d)
            except DesignError as exc:
                raise TargetError(f"n = {n} with the {corner} bounds of [vary]: {exc}") from None


def read_target_file(path: str | pathlib.Path) -> TargetSpec:
    p = pathlib.Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TargetError(f"target file {p} does not exist") from None
    except OSError as exc:
        raise TargetError(f"cannot read target file {p}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise TargetError(f"target file {p} is not valid TOML: {exc}") from None
    spec = parse_targets(data, p.parent)
    spec.source = str(p)
    return spec


# --------------------------------------------------------------------------- what a solve says


def station_angles(result, i: int) -> list[dict]:
    """The bending angle at every ring of cells of point i of a PathResult: s = j / n from
    the fixed end (j = 0 clamped, 0 deg; j = n the top cap, the tip angle). A ring's angle
    is that of the normal of the plane fitted through its bar-end nodes (least squares, by
    SVD), oriented along the centreline; the top ring is slaved to the cap, so its angle is
    the cap's rotation exactly."""
    model, x = result.model, result.positions[i]
    rings = model.info["rings"]
    n = len(rings)
    centre = result.centerline_mm(i)  # ring centroids, then the tip
    out = []
    for j, lv in enumerate(rings):
        pts = x[lv]
        normal = np.linalg.svd(pts - pts.mean(axis=0))[2][-1]
        along = centre[min(j + 1, n)] - centre[max(j - 1, 0)]
        if normal @ along < 0:
            normal = -normal
        out.append(
            {"s": j / n, "angle_deg": math.degrees(math.acos(min(1.0, max(-1.0, normal[2]))))}
        )
    out.append({"s": 1.0, "angle_deg": result.points[i].angle_deg})
    return out


def angle_at_station(stations: list[dict], s: float) -> float:
    """The angle at s in 0..1, linear between the rings."""
    ss = [st["s"] for st in stations]
    return float(np.interp(s, ss, [st["angle_deg"] for st in stations]))


def direction_deg(tip_mm) -> float | None:
    """Azimuth of the tip's sideways displacement, deg in [0, 360); None when it is straight."""
    x, y = float(tip_mm[0]), float(tip_mm[1])
    if math.hypot(x, y) < 1e-6:
        return None
    return math.degrees(math.atan2(y, x)) % 360.0


def trust_report(max_stretch: float | None, max_beam_strain: float | None, limits=None) -> dict:
    """The largest rubber stretch and beam strain beside the ranges they can be trusted
    over (TRUST), each with its flags and, when the target file set one, its hard limit."""
    limits = limits or {}
    out = {}
    for key, value, limit in (
        ("stretch", max_stretch, limits.get("max_stretch")),
        ("beam_strain", max_beam_strain, limits.get("max_beam_strain")),
    ):
        t = TRUST[key]
        v = None if value is None else float(value)
        flags = []
        if v is not None and v > t["tested_to"]:
            flags.append(f"beyond the tested range ({t['tested']})")
        if v is not None and v > t["doubted_above"] and t["doubted_above"] < t["tested_to"]:
            flags.append(f"beyond the README's doubt ({t['doubt']})")
        if v is not None and t["doubted_above"] >= t["tested_to"] and v > t["tested_to"]:
            flags[-1] += f"; {t['doubt']}"
        out[key] = {
            "value": v,
            "tested_to": t["tested_to"],
            "doubted_above": t["doubted_above"],
            "hard_limit": limit,
            "exceeds_limit": bool(limit is not None and v is not None and v > limit),
            "flags": flags,
        }
    return out
