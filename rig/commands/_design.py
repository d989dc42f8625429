"""The run's design and metadata, shared by `ramp`, `block` and `demo`.

    add_design_arguments(parser)            # --design --hardness --n --specimen --seed
                                            # --specimen-id --cure-window --operator --note
    setup = resolve_run_setup(args, rig_config=None, rig_dir=None)
    setup.design (simulator.Design), setup.design_dict, setup.specimen (virtual rig),
    setup.manifest_extra() -> {"meta": {...}, "design_source": {...}}

Where the design comes from, later sources winning: the simulator's default (n = 8, Shore
70A), the rig file's [actuator] section (`design = "FILE"` and/or Design fields, `hardness`),
`--design FILE` (a whole design: it replaces the rig file's), then `--hardness` and `--n`.
[meta] of the rig file (specimen_id, operator, note and any other key) is overridden by
`--specimen-id`, `--operator`, `--note`. Bad input: one line, exit 2, before anything runs.

A run that names a registered specimen (`--specimen-id`, or [meta] specimen_id; looked up in
the data folder, rig/catalogue.py) takes the specimen's design in place of the rig file's
[actuator] (design_source: "specimen ID", then any --design/--hardness/--n on top), and
records `lab_specimen` (age, rest since its last load, cure window) and meta `rest_s`,
`age_s`. An id that is not registered: exit 2 with the command that registers it.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
from pathlib import Path

from rig.errors import BadInput
from rig.lab_specimens import read_design_file as _read_design_file
from rig.lab_specimens import set_hardness as _set_hardness

META_KEYS = ("specimen_id", "operator", "note")


def add_design_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("actuator and metadata (recorded in the manifest)")
    g.add_argument(
        "--design",
        metavar="FILE",
        help="the actuator's design, a TOML file of simulator Design fields (as `softbend "
        "simulate --design`); the report predicts for it",
    )
    g.add_argument("--hardness", help="Shore A hardness of the cells, e.g. 80A (Table 1)")
    g.add_argument("--n", type=int, metavar="N", help="cells along the tube (default 8)")
    g.add_argument(
        "--specimen",
        metavar="nominal|KEY=VALUE,...",
        help="virtual rig: the specimen tested. Default: the design with T, b, t and E drawn "
        "within manufacturing tolerances from --seed; 'nominal': the design itself; "
        "KEY=VALUE,... (Design fields, e.g. b_mm=1.45,E_MPa=7.5): those fields set",
    )
    g.add_argument(
        "--seed",
        type=int,
        default=None,
        metavar="N",
        help="virtual rig: the seed the specimen is drawn from (default 0, recorded)",
    )
    g.add_argument(
        "--specimen-id",
        metavar="ID",
        help="the tested actuator: a specimen registered in the data folder (`softbend "
        "specimen add ID`); its design is the run's unless --design/--hardness/--n say "
        "otherwise",
    )
    g.add_argument(
        "--cure-window",
        metavar="MIN,MAX",
        help="warn when the specimen's age since casting is outside this (default 16h,28d, "
        "ISO 37; or cure_window in DATA/settings.toml)",
    )
    g.add_argument("--operator", metavar="NAME", help="who ran the test")
    g.add_argument("--note", metavar="TEXT", help="a free note for this run")


@dataclass
class RunSetup:
    design: object  # simulator.Design, nominal: what the report predicts for
    sources: list = field(default_factory=list)
    design_file: str | None = None
    hardness: str | None = None
    meta: dict = field(default_factory=dict)
    specimen: object = None  # rig.specimen.Specimen, virtual rig only
    lab_specimen: dict | None = None  # the registered specimen (Catalogue.run_context)

    @property
    def design_dict(self) -> dict:
        return self.design.to_dict()

    def manifest_extra(self) -> dict:
        src = {"from": self.sources or ["simulator default (n = 8, Shore 70A)"]}
        if self.design_file:
            src["file"] = self.design_file
        if self.hardness:
            src["hardness"] = self.hardness
        extra = {"meta": dict(self.meta), "design_source": src}
        if self.lab_specimen:
            src["specimen_id"] = self.lab_specimen["id"]
            extra["lab_specimen"] = dict(self.lab_specimen)
        return extra

    def virtual_kw(self) -> dict:
        return {"design": self.design, "specimen": self.specimen}


def resolve_run_setup(
    args, rig_config: dict | None = None, rig_dir=None, lab_specimen: dict | None = None
) -> RunSetup:
    """The run's nominal design, its metadata and (virtual rig) its specimen.

    lab_specimen: the registered specimen's run context (Catalogue.run_context): its design
    replaces the rig file's [actuator]; --design / --hardness / --n still override it."""
    from rig.prediction import PAPER_LINE_HINT, PredictionFailed

    try:
        from simulator import Design, DesignError
    except ImportError as exc:  # the design is the simulator's: no design, no prediction
        raise PredictionFailed(
            f"no prediction: the simulator does not import ({exc}); {PAPER_LINE_HINT} "
            "uses the paper's line instead"
        ) from None

    d: dict = {}
    sources: list[str] = []
    design_file = hardness = None
    actuator = dict((rig_config or {}).get("actuator") or {})
    if actuator:
        base = Path(rig_dir) if rig_dir else Path.cwd()
        f = actuator.pop("design", None)
        if f:
            design_file = str(base / f)
            d = _read_design_file(base / f)
        if "hardness" in actuator:
            hardness = str(actuator["hardness"])
            _set_hardness(d, actuator.pop("hardness"))
        d.update(actuator)
        sources.append("rig file [actuator]")
    replaced = list(sources)  # the rig file's [actuator]: the specimen's design replaces it
    if lab_specimen:
        d = dict(lab_specimen["design"])
        design_file = hardness = None
        sources = [f"specimen {lab_specimen['id']}"]
    if getattr(args, "design", None):
        design_file = str(args.design)
        d = _read_design_file(Path(args.design))
        hardness = None
        sources.append("--design")
    if getattr(args, "hardness", None):
        hardness = args.hardness
        _set_hardness(d, args.hardness)
        sources.append("--hardness")
    if getattr(args, "n", None) is not None:
        d["n"] = args.n
        sources.append("--n")
    if "hardness" in d and "E_MPa" not in d:
        hardness = hardness or str(d["hardness"])
    try:
        design = Design.from_dict(d) if d else Design()
    except (DesignError, ValueError) as exc:
        raise BadInput(f"design: {exc}") from None
    meta = dict((rig_config or {}).get("meta") or {})
    for key in META_KEYS:
        v = getattr(args, key, None)
        if v is not None:
            meta[key] = v
        meta.setdefault(key, None)
    if lab_specimen:
        meta["rest_s"] = lab_specimen.get("rest_s")
        meta["age_s"] = lab_specimen.get("age_s")
    setup = RunSetup(design, sources, design_file, hardness, meta)
    if lab_specimen:
        setup.lab_specimen = lab_specimen
        setup.lab_specimen["design_overridden"] = sources[1:]
        setup.lab_specimen["design_replaced"] = replaced
    return setup


def add_specimen(setup: RunSetup, args) -> RunSetup:
    """The virtual rig's specimen for the run's design (parsed before anything runs)."""
    from rig.specimen import lab_specimen_draw, parse_specimen

    text, seed = getattr(args, "specimen", None), getattr(args, "seed", None)
    if setup.lab_specimen and text is None and seed is None:
        # a registered specimen is drawn from its id's seed (rig.specimen.seed_of_id): before,
        # every registered specimen got the default seed 0, one and the same draw
        setup.specimen = lab_specimen_draw(str(setup.lab_specimen["id"]), setup.design)
        return setup
    setup.specimen = parse_specimen(text, setup.design, seed)
    return setup


def check_virtual_only(args, virtual: bool) -> None:
    if not virtual and (
        getattr(args, "specimen", None) is not None or getattr(args, "seed", None) is not None
    ):
        raise BadInput("--specimen and --seed are for the virtual rig only")


def setup_from_args(args) -> RunSetup:
    """resolve_run_setup for `ramp`/`block`: the rig file (if any) read for [actuator] and
    [meta]; on the virtual rig the specimen too."""
    spec = getattr(args, "rig", None)
    virtual = not spec or spec == "virtual"
    check_virtual_only(args, virtual)
    cfg = rig_dir = None
    if not virtual:
        from rig.devices.rig_config import load_rig_config

        cfg = load_rig_config(spec)
        rig_dir = Path(spec).parent
        if isinstance(cfg.get("camera"), dict):  # checked before any device is opened
            from rig.devices.camera_config import angle_config, capture_settings

            where = f"rig config {spec} [camera]"
            angle_config(cfg["camera"], rig_dir, where)
            capture_settings(cfg["camera"], where)
    lab = lab_specimen_context(args, cfg)
    setup = resolve_run_setup(args, cfg, rig_dir, lab)
    if virtual:
        add_specimen(setup, args)
    return setup


def refresh_lab_specimen(setup: RunSetup, args) -> None:
    """Before a further run of the same command (demo's block after its ramp): the specimen's
    rest and age now, its history including the run just indexed."""
    if not setup.lab_specimen:
        return
    from rig.catalogue import Catalogue

    fresh = Catalogue(getattr(args, "data", None)).run_context(
        setup.lab_specimen["id"], cure_window=getattr(args, "cure_window", None)
    )
    for key in ("design_overridden", "design_replaced"):
        fresh[key] = setup.lab_specimen.get(key, [])
    setup.lab_specimen = fresh
    setup.meta["rest_s"] = fresh["rest_s"]
    setup.meta["age_s"] = fresh["age_s"]


def lab_specimen_context(args, rig_config: dict | None = None) -> dict | None:
    """The registered specimen the run names (--specimen-id, else the rig file's [meta]
    specimen_id) as Catalogue.run_context gives it; None when the run names none. An id that
    is not registered in the data folder is bad input (exit 2) naming the command that
    registers it; the cure-window check (--cure-window, the data folder's settings.toml)."""
    sid = getattr(args, "specimen_id", None)
    if sid is None:
        sid = ((rig_config or {}).get("meta") or {}).get("specimen_id")
    window = getattr(args, "cure_window", None)
    if sid is None or sid == "":
        if window:
            from rig.lab_specimens import CureWindow

            CureWindow.parse(window)  # checked all the same
        return None
    from rig.catalogue import Catalogue

    return Catalogue(getattr(args, "data", None)).run_context(str(sid), cure_window=window)
