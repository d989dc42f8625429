"""The manufacturing tolerances of a design: how far a cast actuator is from its drawing.

They belong to the design, so the simulator owns them: the prediction band
(simulator/band.py) propagates them, and the virtual rig (rig/specimen.py) draws its
specimens from this same table.

Each tolerance is a +/- band taken as +/-3 sigma of a normal distribution, truncated at the
band (SIGMAS_IN_BAND):
- T_mm, the cast Ecoflex tube wall: +/-0.15 mm, ISO 3302-1 class M2 for a closure
  dimension (C) of 0-4 mm: the wall lies between the mould's core and its shell, two mould
  parts, so it is a closure dimension.
- b_mm and t_mm, the cast Hei-Cast 8400 beams (paper, Table 1): +/-0.10 mm, ISO 3302-1
  class M2 for a fixed dimension (F) of 0-4 mm; a resin- or FDM-printed lattice holds
  about the same (+/-0.1 mm is the usual printer figure).
- E_MPa, the rubber batch: +/-5 Shore A, the usual commercial hardness tolerance of
  moulded rubber, mapped to E by the paper's Table 1 (log-linear between its hardnesses, as
  simulator.materials does): about -23 % / +29 % at 70A.

The four are taken as independent (a choice: nothing couples the mould's wall to the
rubber batch's hardness).

    from simulator.tolerances import TOLERANCES, apply_deviations
    d = apply_deviations(Design(), {"T_mm": 1.0, "E_MPa": -2.0})  # z in sigmas
"""

from __future__ import annotations

import math

from simulator.materials import SHORE_A_TO_E_MPA, shore_to_E_MPa

# field: (band, unit, where the band comes from)
TOLERANCES: dict[str, tuple[float, str, str]] = {
    "T_mm": (0.15, "mm", "ISO 3302-1 class M2, closure dimension 0-4 mm (cast tube wall)"),
    "b_mm": (0.10, "mm", "ISO 3302-1 class M2, fixed dimension 0-4 mm (cast or printed beam)"),
    "t_mm": (0.10, "mm", "ISO 3302-1 class M2, fixed dimension 0-4 mm (cast or printed beam)"),
    "E_MPa": (5.0, "Shore A", "commercial hardness tolerance +/-5 Shore A, Table 1 to E"),
}
SIGMAS_IN_BAND = 3.0  # the band is +/-3 sigma; draws beyond it are clipped to it


def shore_of(E_MPa: float) -> float | None:
    """The Shore A of a modulus by Table 1 (log-linear), or None outside it."""
    keys = sorted(SHORE_A_TO_E_MPA)
    for a, b in zip(keys, keys[1:]):
        ea, eb = SHORE_A_TO_E_MPA[a], SHORE_A_TO_E_MPA[b]
        if ea <= E_MPa <= eb:
            return a + (b - a) * math.log(E_MPa / ea) / math.log(eb / ea)
    return None


def E_with_shore_offset(E_MPa: float, d_shore: float) -> float:
    """E shifted by d_shore Shore A along Table 1 (its local log slope off the table)."""
    shore = shore_of(E_MPa)
    if shore is not None:
        target = min(90.0, max(30.0, shore + d_shore))
        if 30.0 < shore + d_shore < 90.0:
            return shore_to_E_MPa(target)
    return E_MPa * math.exp(0.0516 * d_shore)  # ln(11.76 / 7.02) / 10, Table 1 at 70-80A


def clip_sigma(z: float) -> float:
    """A standard normal deviate truncated at the band (+/-SIGMAS_IN_BAND)."""
    return max(-SIGMAS_IN_BAND, min(SIGMAS_IN_BAND, float(z)))


def deviation_changes(nominal, z: dict[str, float], digits: int | None = 4) -> dict:
    """The Design fields of `nominal` moved by z sigmas each ({field: z}, fields of
    TOLERANCES; z clipped to the band). Values rounded to `digits` decimals (the virtual
    rig's specimens are recorded so) unless digits is None."""
    changes = {}
    for name, zi in z.items():
        band, _unit, _src = TOLERANCES[name]
        delta = band * clip_sigma(zi) / SIGMAS_IN_BAND
        nom = getattr(nominal, name)
        value = E_with_shore_offset(nom, delta) if name == "E_MPa" else nom + delta
        changes[name] = round(value, digits) if digits is not None else value
    return changes


def apply_deviations(nominal, z: dict[str, float], digits: int | None = 4):
    """`nominal` (a simulator.Design) with its fields moved by z sigmas (deviation_changes).
    Raises simulator.DesignError for a combination that breaks a design rule."""
    return nominal.replace(**deviation_changes(nominal, z, digits))


def tolerance_table() -> dict:
    """The table as plain data (manifests, JSON documents)."""
    return {
        k: {"band": band, "unit": unit, "source": src, "sigmas_in_band": SIGMAS_IN_BAND}
        for k, (band, unit, src) in TOLERANCES.items()
    }
