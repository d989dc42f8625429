"""The rubber layer on top of the elastic model: Mullins softening, cyclic softening, creep
and play, as one phenomenological law of the pressure history (RubberParams, RubberLayer).

The elastic FE model (simulator.solve_path) knows none of these; a cast rubber has all of
them. Two users share this one law: the virtual rig's specimen (rig.specimen, rig.virtual:
the twin bends as the elastic solution at the law's effective pressure) and the fit
(simulator.fit_law: the model it fits to a run's whole history is the elastic path read at
the same law's effective pressure, with the Mullins softening and the play fitted). That
the fit's law has the twin's form is stated wherever the fit's coverage is reported: the
virtual study tests the fit's arithmetic and its intervals, not the law's form, which on a
real rubber is a hypothesis the lack-of-fit test checks.

    layer = RubberLayer(RubberParams()); layer.step(kPa, dt_s); layer.angle_pressure()
    effective_pressures(history, params) -> the angle pressure at the end of each step
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

VALVE_TAU_S = 0.5  # the ITV2050's step response, first order (rig.virtual's order)
DT_S = 0.05  # the law's time step through a reconstructed history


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

    def __init__(self, params: RubberParams | None = None, memory=None):
        self.p = params or RubberParams()
        # what the specimen brought from its earlier runs: rig.specimen.Memory (p_max_kPa,
        # cyclic) or None (virgin rubber)
        self.memory = memory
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

    def rest(self, seconds: float) -> None:
        """A rest at 0 kPa (between runs): the play closes, the creep relaxes, and the
        Mullins memory recovers (recovered_fraction), the cyclic softening with it."""
        s = max(0.0, float(seconds))
        self._play = 0.0
        if self.p.creep_tau_s > 0:
            self._creep *= math.exp(-s / self.p.creep_tau_s)
        left = recovered_fraction(s, self.p)
        self.p_max *= left
        self.cyclic *= left
        self._cyclic_top = self.p_max
        self._at_top = False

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


def recovered_fraction(rest_s: float | None, params: RubberParams | None = None) -> float:
    """The part of the Mullins memory left after `rest_s` at rest (1.0 right after a load):
    recovery_permanent + (1 - recovery_permanent) exp(-rest / recovery_tau_h)."""
    p = params or RubberParams()
    if rest_s is None or rest_s <= 0:
        return 1.0
    tau_s = p.recovery_tau_h * 3600.0
    return p.recovery_permanent + (1.0 - p.recovery_permanent) * math.exp(-rest_s / tau_s)


@dataclass(frozen=True)
class Rest:
    """A history's rest at 0 kPa between runs (seconds): the creep relaxes, the play
    closes, the Mullins memory recovers by recovered_fraction."""

    seconds: float


@dataclass(frozen=True)
class Restart:
    """A history's run that began from this memory (rig.specimen.Memory or None: virgin),
    as the virtual rig's manifest records it: the law starts afresh from it."""

    memory: object = None


def effective_pressures(
    history: Sequence,
    params: RubberParams | None = None,
    memory=None,
    valve_tau_s: float = VALVE_TAU_S,
    dt_s: float = DT_S,
) -> list[float]:
    """The pressure whose elastic angle is the specimen's angle at the end of each step.

    history: the steps in order, (duration_s, reading_kPa): how long the step lasted (from
    the previous step's end to its own) and the calibrator's settled reading; between runs
    a Rest or a Restart. The chamber pressure between readings is reconstructed as the
    valve's first-order approach from the previous reading to this one (valve_tau_s), the
    law stepped at dt_s through it; the history starts at 0 kPa with `memory` (None:
    virgin rubber). Returns one pressure per step (Rest and Restart give none)."""
    layer = RubberLayer(params, memory=memory)
    out: list[float] = []
    prev = 0.0
    for item in history:
        if isinstance(item, Restart):
            layer, prev = RubberLayer(params, memory=item.memory), 0.0
            continue
        if isinstance(item, Rest):
            layer.rest(item.seconds)
            prev = 0.0
            continue
        duration, reading = item
        n = max(1, int(round(max(float(duration), dt_s) / dt_s)))
        for k in range(1, n + 1):
            layer.step(reading + (prev - reading) * math.exp(-k * dt_s / valve_tau_s), dt_s)
        out.append(layer.angle_pressure())
        prev = float(reading)
    return out
