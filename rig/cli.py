"""The `softbend` command line.

Each subcommand lives in its own module under `rig/commands/` and exposes
`register(subparsers)`, which adds its parser and sets `func(args) -> int`.
Modules are found by name, so adding a command touches no shared file.

Contract (ARCHITECTURE.md): `--json` prints one JSON document on stdout and nothing
else there; human text goes to stderr; exit 0 ok, 2 bad input (one line), 1 run failed.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys

from rig import __version__
from rig.errors import BadInput, RunFailed


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage error in one line and exits 2, never a traceback."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def command_modules() -> list[str]:
    import rig.commands as pkg

    return sorted(m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_"))


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="softbend",
        description="Test rig and simulator for pneumatic soft bending actuators "
        "programmed with auxetic metamaterials.",
    )
    parser.add_argument("--version", action="version", version=f"softbend {__version__}")
    subparsers = parser.add_subparsers(
        title="commands", dest="command", metavar="COMMAND", parser_class=OneLineParser
    )
    for name in command_modules():
        module = importlib.import_module(f"rig.commands.{name}")
        module.register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except BadInput as exc:
        print(f"softbend {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"softbend {args.command}: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"softbend {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug, or a failure nobody anticipated: still one line
        if os.environ.get("SOFTBEND_DEBUG"):
            raise
        print(
            f"softbend {args.command}: failed: {type(exc).__name__}: {exc} "
            "(set SOFTBEND_DEBUG=1 for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
