"""Which simulator core made a result: the fingerprint of the model's own source.

Shared by reproduce.py (results.json, REPRODUCTION.md) and identify.py (identify.json),
so that neither imports the other for it. Not part of the core itself."""

from __future__ import annotations

import ast
import hashlib
from pathlib import Path

HERE = Path(__file__).resolve().parent
# run the model or read its results, are not the model (no recorded number depends on them)
SCRIPTS = (
    "bench.py",
    "fit.py",
    "provenance.py",
    "inverse.py",
    "targets.py",
    "layouts.py",
    "design_bench.py",
    "design_band.py",
)
# band (the prediction band) runs the model; tolerances is the table it and the virtual rig
# draw from, which no nominal solve reads
SCRIPT_PREFIXES = ("reproduce", "identify", "sweep", "band", "tolerances", "fit_", "rubber")


def is_core_file(name: str) -> bool:
    """The model's own source: simulator/*.py without the scripts that run it (sweep*, bench,
    fit, reproduce*, identify*, band*), the tolerance table and this module."""
    return name not in SCRIPTS and not name.startswith(SCRIPT_PREFIXES)


def code_of(source: str) -> str:
    """The code of a module without its comments and docstrings (prose does not change
    the model), as an AST dump without line numbers."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def core_fingerprint(folder: Path = HERE) -> str:
    """A hash of the simulator core's code (comments and docstrings excluded)."""
    h = hashlib.sha256()
    for path in sorted(Path(folder).glob("*.py")):
        if is_core_file(path.name):
            h.update(path.name.encode() + b"\0" + code_of(path.read_text()).encode())
    return h.hexdigest()[:16]
