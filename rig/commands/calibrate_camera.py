"""`softbend calibrate-camera`: camera matrix and distortion from board views."""

from __future__ import annotations

import json
import sys

from rig.units import quantity_arg


def _squares(text: str):
    import argparse

    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give squares as COLSxROWS, e.g. 7x5") from None
    if a < 3 or b < 3:
        raise argparse.ArgumentTypeError("a board needs at least 3x3 squares")
    return (a, b)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate-camera",
        help="calibrate the camera from views of a ChArUco board or chessboard",
        description="Find the board in each image, run cv2.calibrateCamera and write the "
        "camera matrix and distortion to a camera.json that `softbend angle --camera` reads.",
    )
    p.add_argument("images", nargs="+", metavar="IMAGE|DIR", help="views of the board")
    p.add_argument("--board", choices=["charuco", "chessboard"], default="charuco")
    p.add_argument("--squares", type=_squares, default=(7, 5), help="COLSxROWS (default 7x5)")
    p.add_argument(
        "--square-mm",
        type=quantity_arg("length", "mm", minimum=0.1),
        default=20.0,
        help="square side in mm (default 20)",
    )
    p.add_argument(
        "--marker-mm",
        type=quantity_arg("length", "mm", minimum=0.1),
        default=15.0,
        help="ChArUco marker side in mm (default 15)",
    )
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco dictionary")
    p.add_argument("--out", default="camera.json", metavar="FILE", help="camera file to write")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.errors import BadInput, RunFailed
    from vision.calibration import BoardSpec, calibrate_camera, save_camera
    from vision.frames import expand_inputs, read_image
    from vision.synth import ARUCO_DICTS

    if args.dictionary not in ARUCO_DICTS:
        raise BadInput(f"unknown ArUco dictionary {args.dictionary!r}")
    try:
        spec = BoardSpec(args.board, args.squares, args.square_mm, args.marker_mm, args.dictionary)
        files = [p for p, kind in expand_inputs(args.images) if kind == "image"]
        images = [read_image(p) for p in files]
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    if not images:
        raise BadInput("no images given")
    try:
        cal, report = calibrate_camera(images, spec, names=[str(p) for p in files])
    except ValueError as exc:
        raise RunFailed(str(exc)) from None
    save_camera(args.out, cal, report)
    doc = {"out": str(args.out), **cal.to_dict(), **{k: v for k, v in report.items()}}
    if args.json:
        print(json.dumps(doc))
    else:
        fx = cal.camera_matrix[0, 0]
        print(
            f"calibrated from {len(report['images_used'])} of {len(images)} images: "
            f"rms {report['rms_px']:.3f} px, fx {fx:.1f} px -> {args.out}",
            file=sys.stderr,
        )
    return 0
