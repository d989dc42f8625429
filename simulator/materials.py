"""Material data of the paper in one place.

Table 1 of Pan et al. (2020): Shore A hardness of Hei-Cast 8400 -> Young's modulus (MPa),
fitted by the authors from uniaxial tests up to 5 % strain. Between the tabulated
hardnesses we interpolate log(E) linearly (our choice: E grows roughly exponentially with
Shore A); outside 30A-90A there is no data and we refuse.
"""

from __future__ import annotations

import math
import re

SHORE_A_TO_E_MPA: dict[int, float] = {
    30: 1.15,
    40: 1.44,
    50: 2.09,
    60: 3.67,
    70: 7.02,
    80: 11.76,
    90: 19.46,
}

ECOFLEX_0030_MU_MPA = 0.05  # shear modulus of the tube rubber, paper Sect. 3
CELL_POISSON_RATIO = 0.33  # Hei-Cast 8400 cells, paper Table 2

_SHORE_RE = re.compile(r"^\s*(?:shore\s*)?(\d+(?:\.\d+)?)\s*A?\s*$", re.IGNORECASE)


def parse_shore(text: str | float | int) -> float:
    """`70A`, `70`, `Shore 70A` -> 70.0. Raises ValueError with a one-line reason."""
    if isinstance(text, int | float) and not isinstance(text, bool):
        value = float(text)
    else:
        match = _SHORE_RE.match(str(text))
        if not match:
            raise ValueError(f"cannot read {text!r} as a Shore A hardness (e.g. 70A)")
        value = float(match[1])
    lo, hi = min(SHORE_A_TO_E_MPA), max(SHORE_A_TO_E_MPA)
    if not lo <= value <= hi:
        raise ValueError(f"Shore hardness {value:g}A is outside Table 1 ({lo}A-{hi}A)")
    return value


def shore_to_E_MPa(hardness: str | float | int) -> float:
    """Young's modulus (MPa) for a Shore A hardness, by Table 1."""
    shore = parse_shore(hardness)
    keys = sorted(SHORE_A_TO_E_MPA)
    for a, b in zip(keys, keys[1:]):
        if a <= shore <= b:
            ea, eb = math.log(SHORE_A_TO_E_MPA[a]), math.log(SHORE_A_TO_E_MPA[b])
            return math.exp(ea + (eb - ea) * (shore - a) / (b - a))
    raise AssertionError("unreachable")  # parse_shore bounds the value
