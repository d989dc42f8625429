"""The virtual rig's specimen: an actuator of its own, not the predictor.

A real actuator is never exactly its drawing. The virtual rig therefore tests a *specimen*:
the run's nominal design with its wall T, beams b and t and its rubber batch's E drawn
within manufacturing tolerances (from a seed, recorded), or set by hand
(`--specimen b_mm=1.45,E_MPa=7.5`), or the nominal design itself (`--specimen nominal`).
Its elastic angle and blocking force come from solving the specimen with the simulator
(rig.virtual.predict, cached on disk like every prediction). On top of that elastic
solution sits a phenomenological rubber layer the simulator does not have (RubberLayer):
Mullins softening after the first loading, creep during a dwell, and rate-independent
hysteresis between the up and down branches.

Tolerances (TOLERANCES, owned by simulator/tolerances.py, where each band and its source
is stated, and re-exported here): T, b, t and the rubber's hardness, each a +/- band taken
as +/-3 sigma of a normal distribution, truncated at the band; the prediction band
(simulator/band.py) draws from the same table.

A registered specimen (rig.catalogue) on the virtual rig is lab_specimen_draw(id, design):
drawn from seed_of_id(id) (SHA-256 of the id: the same draw everywhere), its rubber's memory
(Memory: the Mullins maximum and the cyclic softening) from the catalogue's max_kPa_ever and
the rest since its last load, recovering at rest partly and slowly (recovered_fraction).

Rubber layer parameters (RubberParams) are choices of a plausible order for a filled or cast
elastomer, not measurements of this material; they are stated in the manifest of every
virtual run.
"""

from __future__ import annotations

import dataclasses
import math
import random
from dataclasses import dataclass, field

from rig.errors import BadInput

# The tolerances belong to the design: the simulator owns them (simulator/tolerances.py,
# also the prediction band's); re-exported here so the virtual rig draws from that table.
# the rubber layer is the twin's and the fit's (simulator/rubber.py): one law, re-exported
from simulator.rubber import RubberLayer, RubberParams, recovered_fraction  # noqa: F401
from simulator.tolerances import (  # noqa: F401  (TOLERANCES, SIGMAS_IN_BAND re-exported)
    SIGMAS_IN_BAND,
    TOLERANCES,
    deviation_changes,
    tolerance_table,
)

DEFAULT_SEED = 0


@dataclass(frozen=True)
class Memory:
    """What a registered specimen's rubber remembers at the start of a run: the Mullins
    memory (the largest pressure so far, recovered over the rest since its last load) and
    the cyclic softening at it. From the catalogue's load history (memory_from_history)."""

    p_max_kPa: float = 0.0
    cyclic: float = 0.0
    max_kPa_ever: float | None = None
    rest_s: float | None = None
    remaining: float = 1.0  # the part of the memory left after the rest

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def memory_from_history(
    max_kPa_ever: float | None, rest_s: float | None, params: RubberParams | None = None
) -> Memory | None:
    """The rubber's memory from a specimen's load history (the catalogue's max_kPa_ever and
    the rest since its last load); None for a specimen never loaded. Its earlier loading is
    taken to have brought the cyclic softening to cyclic_max (a choice: the catalogue keeps
    the highest pressure, not the number of cycles at it)."""
    p = params or RubberParams()
    if max_kPa_ever is None or not math.isfinite(max_kPa_ever) or max_kPa_ever <= p.play_kPa:
        return None
    left = recovered_fraction(rest_s, p)
    top = max_kPa_ever - p.play_kPa  # the play pressure the rubber saw
    return Memory(
        p_max_kPa=round(top * left, 4),
        cyclic=round(p.cyclic_max * left, 5),
        max_kPa_ever=max_kPa_ever,
        rest_s=rest_s,
        remaining=round(left, 5),
    )


def seed_of_id(specimen_id: str) -> int:
    """A registered specimen's seed: the first 8 bytes of SHA-256 of its id (stable across
    runs, processes and machines; not Python's salted hash())."""
    import hashlib

    digest = hashlib.sha256(f"softbend-lab-specimen:{specimen_id}".encode()).digest()
    return int.from_bytes(digest[:8], "big")


def _design_cls():
    from simulator import Design

    return Design


def design_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(_design_cls())]


@dataclass
class Specimen:
    """The actuator the virtual rig tests: its design and how it came about."""

    design: object  # simulator.Design
    nominal: object  # simulator.Design
    mode: str  # "drawn" | "set" | "nominal"
    seed: int | None = None
    changes: dict = field(default_factory=dict)  # field -> specimen value (differing)
    rubber: RubberParams = field(default_factory=RubberParams)
    lab_specimen_id: str | None = None  # the registered specimen this one stands for
    memory: Memory | None = None  # what its rubber brought from its earlier runs

    def label(self) -> str:
        """One line for banners: 'seed 0: T 2.23 mm, b 1.55 mm, ...'."""
        if self.lab_specimen_id is not None:
            return f"registered specimen {self.lab_specimen_id}, " + self._label()
        return self._label()

    def _label(self) -> str:
        if self.mode == "nominal":
            return "the nominal design itself (--specimen nominal), with the rubber layer"
        parts = []
        for k, v in self.changes.items():
            nom = getattr(self.nominal, k)
            rel = 100.0 * (v - nom) / nom if nom else 0.0
            parts.append(f"{k} {v:.4g} ({rel:+.1f} %)")
        head = f"drawn within tolerances, seed {self.seed}" if self.mode == "drawn" else "set"
        return f"{head}: " + (", ".join(parts) or "no field differs") + ", with the rubber layer"

    def to_dict(self) -> dict:
        return {
            "mode": self.mode,
            "seed": self.seed,
            "label": self.label(),
            "design": self.design.to_dict(),
            "changes": {
                k: {"nominal": getattr(self.nominal, k), "specimen": v}
                for k, v in self.changes.items()
            },
            "tolerances": tolerance_table(),
            "rubber": {
                "model": "Mullins (Ogden-Roxburgh-like on pressure) with cyclic softening, "
                "one creep term, play hysteresis, memory between runs recovering at rest; a "
                "layer on the specimen's elastic FE solution (rig/specimen.py)",
                **self.rubber.to_dict(),
            },
            "lab_specimen_id": self.lab_specimen_id,
            "seed_from": (
                "sha256 of the registered specimen's id (rig.specimen.seed_of_id)"
                if self.lab_specimen_id is not None
                else None
            ),
            "memory": self.memory.to_dict() if self.memory else None,
        }


def draw_specimen(nominal, seed: int = DEFAULT_SEED, rubber: RubberParams | None = None):
    """The nominal design with T, b, t and E drawn within TOLERANCES (deterministic)."""
    rng = random.Random(f"softbend-specimen-{seed}")
    z = {name: rng.gauss(0.0, 1.0) for name in TOLERANCES}  # in the table's order, as ever
    changes = deviation_changes(nominal, z)
    try:
        design = nominal.replace(**changes)
    except ValueError:  # a draw that breaks a design rule (b near g): keep the rule
        safe = {k: v for k, v in changes.items() if k != "b_mm"}
        design = nominal.replace(**safe)
        changes = safe
    return Specimen(design, nominal, "drawn", seed, changes, rubber or RubberParams())


def parse_specimen(text: str | None, nominal, seed: int | None = None) -> Specimen:
    """`--specimen`: None (drawn from the seed), 'nominal', or KEY=VALUE[,KEY=VALUE...] with
    simulator.Design field names. Raises BadInput with one line."""
    seed = DEFAULT_SEED if seed is None else int(seed)
    if text is None or text.strip() == "":
        return draw_specimen(nominal, seed)
    if text.strip().lower() == "nominal":
        return Specimen(nominal, nominal, "nominal", None, {})
    names = design_fields()
    changes: dict = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise BadInput(f"--specimen wants KEY=VALUE[,KEY=VALUE...] or nominal, got {item!r}")
        if key not in names or key == "layout":
            raise BadInput(
                f"--specimen: unknown design field {key!r}; known: "
                + ", ".join(n for n in names if n != "layout")
            )
        try:
            v = float(value)
        except ValueError:
            raise BadInput(f"--specimen {key}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise BadInput(f"--specimen {key}: {value!r} is not a finite number")
        if key in ("m", "n"):
            if not v.is_integer():
                raise BadInput(f"--specimen {key}: a whole number of cells, got {value}")
            v = int(v)
        changes[key] = v
    try:
        design = nominal.replace(**changes)
    except ValueError as exc:  # simulator.DesignError: one line
        raise BadInput(f"--specimen: {exc}") from None
    differing = {k: v for k, v in changes.items() if getattr(nominal, k) != v}
    return Specimen(design, nominal, "set", None, differing)


def lab_specimen_draw(
    specimen_id: str,
    nominal,
    *,
    max_kPa_ever: float | None = None,
    rest_s: float | None = None,
    rubber: RubberParams | None = None,
) -> Specimen:
    """The virtual specimen a registered specimen is: its design drawn within tolerances
    from seed_of_id(id) (the same draw for the same id, everywhere), its rubber's memory
    from its load history (memory_from_history)."""
    rubber = rubber or RubberParams()
    spec = draw_specimen(nominal, seed_of_id(specimen_id), rubber)
    spec.lab_specimen_id = str(specimen_id)
    spec.memory = memory_from_history(max_kPa_ever, rest_s, rubber)
    return spec
