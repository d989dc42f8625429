"""`softbend bench link|sim|vision`: benchmarks that print numbers (never timed tests).

Each benchmark lives with the code it measures and exposes two functions:
`add_arguments(parser)` and `run(args) -> dict`. This module only wires them up, prints
the dict as JSON with --json, or as `key: value` lines otherwise.
"""

from __future__ import annotations

import importlib
import json
import sys

from rig.errors import BadInput

BENCHMARKS = {
    "link": ("rig.link.bench", "serial link to the firmware: telemetry rate, loss, round trip"),
    "sim": ("simulator.bench", "simulator: one design's path and the Figure 6 sweep"),
    "design": ("simulator.design_bench", "inverse design: 3 grades x n 6-12 x b; --layout"),
    "vision": ("vision.bench", "vision: frames per second and accuracy per method"),
    "soak": ("rig.soak", "the demo's ramp run K times beside N CPU-bound processes"),
    "band": ("simulator.band_bench", "the prediction band of one design at six pressures"),
    "fit-coverage": ("rig.fit_coverage", "do the fit's 95 %% intervals contain the truth?"),
}


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="run a benchmark and print its numbers")
    sub = p.add_subparsers(title="benchmarks", dest="benchmark", metavar="BENCHMARK")
    for name, (module_name, help_text) in BENCHMARKS.items():
        q = sub.add_parser(name, help=help_text, description=help_text.replace("%%", "%"))
        q.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            q.set_defaults(func=_missing(name, module_name))
            continue
        module.add_arguments(q)
        q.set_defaults(func=_runner(module))
    p.set_defaults(func=lambda args: (p.print_help(sys.stderr), 2)[1])


def _missing(name, module_name):
    def run(args) -> int:
        raise BadInput(f"benchmark {name!r} is not built yet ({module_name} is missing)")

    return run


def _runner(module):
    def run(args) -> int:
        result = module.run(args)
        if args.json:
            print(json.dumps(result))
        else:
            for key, value in result.items():
                print(f"{key}: {value}")
        return 0

    return run
