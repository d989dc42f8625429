"""Programmable layouts: the N/P maps of cells that `layout = "search"` chooses among.

The map of n x m cells has 2^(n m) settings; the search does not walk them. It chooses among
a family of ring patterns (a choice, stated here): along the tube, from the fixed end, each
ring of cells either bends (the "half" ring: N on one side, P on the other, so that it
curls toward its P side), bends the other way (the half ring turned by 180 deg), or stays
straight (a ring all P or all N: it lengthens or shortens, does not curl). The patterns
say where along the tube the bend happens:

    whole            every ring bends (the paper's "half" layout)
    lower-half       the rings of the fixed half bend, the free half is straight
    upper-half       the free half bends
    lower-2/3, upper-2/3, middle-1/3, ends (the middle third straight)
    s-curve          the fixed half bends one way, the free half the other

each with the straight rings all P or all N (two patterns, except whole and s-curve). The
way it bends (which side) is a rotation of the whole map by k cells round the tube (the
direction of the bend turns by k 360/m deg; the model is symmetric under it up to the
mesh's deterministic jitter): `rotated(rows, k)`. The search fits k to a direction target
after one solve instead of solving every rotation.
"""

from __future__ import annotations

# (name, [(from, to, ring kind)...]): fractions of the length from the fixed end; ring
# kinds: B bends, R bends the other way (B turned 180 deg), S straight (filled in below)
_PATTERNS = (
    ("whole", [(0.0, 1.0, "B")]),
    ("lower-half", [(0.0, 0.5, "B"), (0.5, 1.0, "S")]),
    ("upper-half", [(0.0, 0.5, "S"), (0.5, 1.0, "B")]),
    ("lower-2/3", [(0.0, 2 / 3, "B"), (2 / 3, 1.0, "S")]),
    ("upper-2/3", [(0.0, 1 / 3, "S"), (1 / 3, 1.0, "B")]),
    ("middle-1/3", [(0.0, 1 / 3, "S"), (1 / 3, 2 / 3, "B"), (2 / 3, 1.0, "S")]),
    ("ends", [(0.0, 1 / 3, "B"), (1 / 3, 2 / 3, "S"), (2 / 3, 1.0, "B")]),
    ("s-curve", [(0.0, 0.5, "B"), (0.5, 1.0, "R")]),
)


def ring_row(kind: str, m: int) -> str:
    half = "N" * (m // 2) + "P" * (m - m // 2)  # as Design's "half": bends toward P (-y)
    return {"B": half, "R": rotated_row(half, m // 2), "P": "P" * m, "N": "N" * m}[kind]


def rotated_row(row: str, k: int) -> str:
    """The row turned by k cells in +s: the cell at i goes to i + k."""
    k %= len(row)
    return row[-k:] + row[:-k] if k else row


def rotated(rows: tuple[str, ...], k: int) -> tuple[str, ...]:
    return tuple(rotated_row(r, k) for r in rows)


def pattern_map(segments, n: int, m: int, straight: str) -> tuple[str, ...]:
    """The map (rows top first, as Design wants) of a pattern for n rings."""
    kinds = []
    for j in range(n):  # j = 0 at the fixed (bottom) end
        centre = (j + 0.5) / n
        kind = next(k for a, b, k in segments if a <= centre < b or (b == 1.0 and centre >= a))
        kinds.append(straight if kind == "S" else kind)
    return tuple(ring_row(k, m) for k in reversed(kinds))


def layout_family(n: int, m: int) -> list[tuple[str, tuple[str, ...]]]:
    """[(name, map), ...]: the patterns for n rings of m cells, distinct maps only."""
    out, seen = [], set()
    for name, segments in _PATTERNS:
        kinds = ("P", "N") if any(k == "S" for _, _, k in segments) else ("P",)
        for straight in kinds:
            rows = pattern_map(segments, n, m, straight)
            label = f"{name}/{straight}" if len(kinds) > 1 else name
            if rows not in seen:
                seen.add(rows)
                out.append((label, rows))
    return out
