"""`softbend materials`: the paper's Table 1, Shore A hardness -> Young's modulus."""

from __future__ import annotations

import json


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "materials",
        help="Shore A hardness to Young's modulus (the paper's Table 1)",
        description="Print Table 1 of the paper, or the modulus for one hardness "
        "(log-linear between tabulated values).",
    )
    p.add_argument("hardness", nargs="?", help="a Shore A hardness, e.g. 70A")
    p.add_argument("--json", action="store_true", help="print JSON on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    # here, not at the top: `import simulator.materials` loads the simulator package (scipy),
    # which every softbend command's start-up would pay for
    from rig.errors import BadInput
    from simulator.materials import SHORE_A_TO_E_MPA, shore_to_E_MPa

    if args.hardness is not None:
        try:
            rows = {args.hardness: round(shore_to_E_MPa(args.hardness), 4)}
        except ValueError as exc:
            raise BadInput(str(exc)) from None
    else:
        rows = {f"{k}A": v for k, v in SHORE_A_TO_E_MPA.items()}
    if args.json:
        print(json.dumps([{"hardness": k, "E_MPa": v} for k, v in rows.items()]))
    else:
        for k, v in rows.items():
            print(f"{k:>6}  {v:8.3f} MPa")
    return 0
