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
from simulator.tolerances import (  # noqa: F401  (TOLERANCES, SIGMAS_IN_BAND re-exported)
    SIGMAS_IN_BAND,
    TOLERANCES,
    deviation_changes,
    tolerance_table,
)

DEFAULT_SEED = 0


@dataclass(frozen=True)
class RubberParams:
    """The phenomenological rubber layer (choices, stated in every virtual manifest).

    mullins_max: stiffness loss below the largest pressure seen so far, as p -> 0
      (Ogden-Roxburgh-like: eta = 1 - mullins_max erf((p_max - p) / mullins_width_kPa)).
      Filled rubbers lose 10-30 % on reloading after a first stretch; 10 % is taken here.
    creep_fraction, creep_tau_s: one standard-linear-solid term; a held pressure bends the
      specimen a further 6 % with a 4 s time constant.
    play_kPa: half-width of a play operator on pressure: internal friction, a
      rate-independent loop between the up and down branches.

    cyclic_max, cyclic_rate: cyclic softening on top of the ideal Mullins curve (which meets
      the first loading again at the previous maximum): each unloading from the top of the
      loading history softens the specimen at that top a further cyclic_rate of what is left
      of cyclic_max (4 %: 2.4 %, 3.4 %, 3.8 % ... after 1, 2, 3 cycles), so the peak angles
      of successive cycles converge, as preconditioning relies on; it fades above the
      previous maximum (virgin material there) over mullins_width_kPa.
    recovery_tau_h, recovery_permanent: the memory between runs (rig.specimen.Memory): at
      rest the Mullins memory recovers towards a permanent part, exponentially:
      memory(rest) = recovery_permanent + (1 - recovery_permanent) exp(-rest / tau); 8 h
      and 60 % are choices. Mullins (1948, J. Rubber Res. 17, 180) found the softening of
      filled rubber recovers only in part at room temperature, over days (faster when
      heated); the review of Diani, Fayolle and Gilormini (2009, Eur. Polym. J. 45,
      601-612) keeps that picture: recovery is partial and slow, temperature speeds it.
    """

    mullins_max: float = 0.10
    mullins_width_kPa: float = 8.0
    creep_fraction: float = 0.06
    creep_tau_s: float = 4.0
    play_kPa: float = 0.25
    cyclic_max: float = 0.04
    cyclic_rate: float = 0.6
    recovery_tau_h: float = 8.0
    recovery_permanent: float = 0.6

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class RubberLayer:
    """Pressure in, the pressure the elastic specimen 'feels' out (state: history).

    effective = creep(play(p)) / eta(play(p), p_max): the angle is the elastic solution at
    the effective pressure. The blocking force takes the play only: a uniform softening of
    a structure loaded by pressure scales its free deflection and its stiffness alike, so
    the held-tip reaction stays, to first order, what the elastic solution says."""

    TOP_BAND_KPA = 1.0  # within this of p_max the loading is "at the top"

    def __init__(self, params: RubberParams | None = None, memory: Memory | None = None):
        self.p = params or RubberParams()
        self.memory = memory  # what the specimen brought from its earlier runs (or None)
        self.p_max = memory.p_max_kPa if memory else 0.0  # the largest (play) pressure so far
        self.cyclic = memory.cyclic if memory else 0.0  # cyclic softening at the top so far
        self.cycles_at_top = 0
        self._cyclic_top = self.p_max  # the cyclic softening holds up to this pressure
        self._at_top = False
        self._play = 0.0
        self._creep = 0.0  # delayed part of the effective pressure, kPa

    def step(self, kPa: float, dt: float) -> None:
        h = self.p.play_kPa
        x = max(0.0, float(kPa))
        if x > self._play + h:
            self._play = x - h
        elif x < self._play - h:
            self._play = max(0.0, x + h)
        self.p_max = max(self.p_max, self._play)
        if self.p_max > 0 and self._play >= self.p_max - self.TOP_BAND_KPA:
            self._at_top = True
        elif self._at_top and self._play < 0.5 * self.p_max:
            # unloaded from the top: one more cycle of softening there
            self._at_top = False
            self.cycles_at_top += 1
            self.cyclic += (self.p.cyclic_max - self.cyclic) * self.p.cyclic_rate
            self._cyclic_top = self.p_max
        if dt > 0 and self.p.creep_tau_s > 0:
            target = self.p.creep_fraction * self._play
            a = 1.0 - math.exp(-dt / self.p.creep_tau_s)
            self._creep += (target - self._creep) * a

    def mullins_eta(self) -> float:
        if self.p_max <= 0:
            return 1.0
        gap = max(0.0, self.p_max - self._play)
        eta = 1.0 - self.p.mullins_max * math.erf(gap / self.p.mullins_width_kPa)
        # the cyclic softening holds up to the top it was made at; above it, virgin rubber
        above = max(0.0, self._play - self._cyclic_top)
        return eta * (1.0 - self.cyclic * math.exp(-above / self.p.mullins_width_kPa))

    def angle_pressure(self) -> float:
        """The pressure whose elastic angle is the specimen's angle now."""
        return (self._play + self._creep) / self.mullins_eta()

    def force_pressure(self) -> float:
        return self._play

    def state(self) -> dict:
        return {
            "p_max_kPa": round(self.p_max, 3),
            "play_kPa": round(self._play, 3),
            "creep_kPa": round(self._creep, 4),
            "cyclic": round(self.cyclic, 5),
            "cycles_at_top": self.cycles_at_top,
        }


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


def recovered_fraction(rest_s: float | None, params: RubberParams | None = None) -> float:
    """The part of the Mullins memory left after `rest_s` at rest (1.0 right after a load):
    recovery_permanent + (1 - recovery_permanent) exp(-rest / recovery_tau_h)."""
    p = params or RubberParams()
    if rest_s is None or rest_s <= 0:
        return 1.0
    tau_s = p.recovery_tau_h * 3600.0
    return p.recovery_permanent + (1.0 - p.recovery_permanent) * math.exp(-rest_s / tau_s)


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
