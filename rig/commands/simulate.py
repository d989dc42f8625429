"""`softbend simulate`: one design's bending-angle path from the bundled FE simulator.

With `--blocking [FIXTURE]` the tip is held by the fixture (pinned, clamped, contact; see
simulator/blocking.py) and the blocking force is printed instead of the angle.
With `--band` the prediction band from the manufacturing tolerances (rig/commands/_band.py,
simulator/band.py).
Exit 0 when every requested pressure converged; 1 when the path stopped early (limit
point or failed solve; the points up to the last converged pressure are still printed,
with the reason); 2 on bad input.
"""

from __future__ import annotations

import json
import sys

from rig.units import list_arg, quantity_arg

DEFAULT_PRESSURES_KPA = [5.0, 15.0, 25.0, 30.0]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate one design's bending angle versus pressure",
        description="Inflate one actuator design in the reduced nonlinear FE model "
        "(co-rotational beams for the cells, Neo-Hookean membrane for the tube) and print "
        "the bending angle at each pressure.",
    )
    p.add_argument("--n", type=int, help="cells along the tube (default 8)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--E",
        type=quantity_arg("modulus", "MPa", minimum=0.0),
        help="Young's modulus of the cells, MPa (default 7.02 = Shore 70A)",
    )
    g.add_argument("--hardness", help="Shore A hardness of the cells, e.g. 70A (Table 1)")
    p.add_argument(
        "--pressures",
        type=list_arg("pressure", "kPa", minimum=0.0, maximum=30.0),
        default=DEFAULT_PRESSURES_KPA,
        help="comma-separated pressures, kPa (default 5,15,25,30; at most 30)",
    )
    p.add_argument(
        "--layout", help="half, ppr, npr, or a FILE with n rows of m N/P characters (top row first)"
    )
    p.add_argument("--design", metavar="FILE", help="a design TOML file (Design fields)")
    p.add_argument("--vtu", metavar="DIR", help="write the deformed meshes as VTU files here")
    p.add_argument("--png", metavar="FILE", help="write a side-view rendering here")
    p.add_argument("--nsub", type=int, default=None, help="elements per beam (default 1)")
    p.add_argument(
        "--tube-nodes",
        choices=["junctions", "all"],
        default=None,
        help="nodes the tube triangles use (default junctions, the paper's)",
    )
    p.add_argument(
        "--blocking",
        nargs="?",
        const="pinned",
        choices=["pinned", "clamped", "contact"],
        default=None,
        metavar="FIXTURE",
        help="hold the tip and print the blocking force instead of the angle; FIXTURE is "
        "pinned (default: position held, rotation free), clamped (rigid connector) or "
        "contact (tip bears on a flat frictionless face)",
    )
    p.add_argument(
        "--no-trace-limit",
        action="store_true",
        help="stop at a limit point under pressure control instead of tracing the maximum "
        "pressure and the branch past it under volume control",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    from rig.commands._band import add_band_arguments

    add_band_arguments(p)
    p.set_defaults(func=run)


def build_design(args):
    from rig.errors import BadInput
    from simulator.design import Design, DesignError, read_layout_file

    try:
        base = Design.from_toml(args.design) if args.design else Design()
        changes = {}
        if args.n is not None:
            changes["n"] = args.n
        if args.E is not None:
            changes["E_MPa"] = args.E
        if args.hardness is not None:
            from simulator.materials import shore_to_E_MPa

            changes["E_MPa"] = shore_to_E_MPa(args.hardness)
        if args.layout is not None:
            lay = args.layout.strip()
            changes["layout"] = (
                lay.lower() if lay.lower() in ("half", "ppr", "npr") else (read_layout_file(lay))
            )
        return base.replace(**changes) if changes else base
    except (DesignError, ValueError) as exc:
        raise BadInput(str(exc)) from None


def run(args) -> int:
    from rig.errors import BadInput
    from simulator.path import DEFAULT_NSUB, DEFAULT_TUBE_NODES, solve_path

    design = build_design(args)
    nsub = args.nsub if args.nsub is not None else DEFAULT_NSUB
    if not 1 <= nsub <= 8:
        raise BadInput(f"--nsub must be between 1 and 8, got {nsub}")
    pressures = sorted(set([0.0] + list(args.pressures)))
    if getattr(args, "band", False):  # the prediction band (rig/commands/_band.py)
        from rig.commands._band import run_band

        return run_band(args, design, pressures, nsub)
    if args.blocking is not None:
        if args.vtu or args.png:
            raise BadInput("--vtu and --png draw the free path; they do not go with --blocking")
        return _run_blocking(args, design, pressures, nsub)

    def progress(p_kPa, angle_deg):
        print(
            f"softbend simulate: {p_kPa:7.3f} kPa  {angle_deg:7.2f} deg",
            file=sys.stderr,
            flush=True,
        )

    res = solve_path(
        design,
        pressures,
        progress=progress,
        nsub=nsub,
        tube_nodes=args.tube_nodes or DEFAULT_TUBE_NODES,
        trace_limit=not args.no_trace_limit,
    )
    doc = res.to_dict()
    from simulator.targets import station_angles  # the angle at every ring of cells

    for i, point in enumerate(doc["points"]):
        point["stations"] = station_angles(res, i)
    if args.vtu:
        from simulator.output import write_vtu

        paths = write_vtu(res, args.vtu)
        doc["vtu"] = [str(p) for p in paths]
    if args.png:
        from simulator.output import render_png

        doc["png"] = str(render_png(res, args.png))
    if args.json:
        print(json.dumps(doc))
    else:
        print(
            f"{'pressure_kPa':>12} {'angle_deg':>10} {'tip_y_mm':>9} {'volume_mm3':>11} "
            f"{'max_stretch':>11} {'beam_strain':>11}"
        )
        for p in res.points:
            print(
                f"{p.pressure_kPa:12.3f} {p.angle_deg:10.3f} {p.tip_mm[1]:9.3f} "
                f"{p.volume_mm3:11.1f} {p.max_stretch:11.3f} {p.max_beam_strain:11.4f}"
            )
        if res.limit_kPa is not None:
            print(f"limit point: maximum pressure {res.limit_kPa:.3f} kPa; past it:")
            for p in res.post_limit:
                print(
                    f"{p.pressure_kPa:12.3f} {p.angle_deg:10.3f} {p.tip_mm[1]:9.3f} "
                    f"{p.volume_mm3:11.1f} {p.max_stretch:11.3f} {p.max_beam_strain:11.4f}"
                )
        print(
            f"dofs {res.dofs}, Newton iterations {res.newton_iterations}, wall {res.wall_s:.2f} s",
            file=sys.stderr,
        )
    if not res.converged:
        print(
            f"softbend simulate: not converged beyond {res.last_converged_kPa:g} kPa: {res.reason}",
            file=sys.stderr,
        )
        return 1
    return 0


def _run_blocking(args, design, pressures, nsub) -> int:
    from simulator.blocking import FIXTURE_TEXT, solve_blocking
    from simulator.path import DEFAULT_TUBE_NODES

    res = solve_blocking(
        design,
        pressures,
        fixture=args.blocking,
        nsub=nsub,
        tube_nodes=args.tube_nodes or DEFAULT_TUBE_NODES,
    )
    if args.json:
        print(json.dumps(res.to_dict()))
    else:
        print(f"fixture: {res.fixture} ({FIXTURE_TEXT[res.fixture]})")
        print(f"{'pressure_kPa':>12} {'force_N':>9} {'axial_N':>9} {'moment_Nmm':>11}")
        for p in res.points:
            print(
                f"{p.pressure_kPa:12.3f} {p.force_N:9.4f} {p.sensor_N[2]:9.3f} {p.moment_Nmm:11.2f}"
            )
        print(
            f"dofs {res.dofs}, Newton iterations {res.newton_iterations}, wall {res.wall_s:.2f} s",
            file=sys.stderr,
        )
    if res.reason:
        print(f"softbend simulate: {res.reason}", file=sys.stderr)
    return 0 if res.converged else 1
