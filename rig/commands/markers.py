"""`softbend markers`: a printable sheet of the two cover markers (true size, scale bar)."""

from __future__ import annotations

import json
import sys

from rig.units import quantity_arg


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "markers",
        help="write a printable sheet of the ArUco markers for the covers",
        description="Write an A4 sheet (PDF, PNG or SVG) with the base-cover and top-cover "
        "markers at their true size and a 50 mm scale bar; optionally a calibration board.",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="sheet to write (.pdf/.png/.svg)")
    p.add_argument("--dictionary", default="DICT_4X4_50")
    p.add_argument("--ids", default="0,1", help="marker ids, comma separated (default 0,1)")
    p.add_argument(
        "--marker-mm",
        type=quantity_arg("length", "mm", minimum=3, maximum=80),
        default=20.0,
        help="side of each marker's black square in mm (default 20)",
    )
    p.add_argument("--dpi", type=int, default=600, help="resolution of a PNG sheet (default 600)")
    p.add_argument("--board", choices=["charuco", "chessboard"], help="also draw this board")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from rig.errors import BadInput
    from vision.synth import ARUCO_DICTS

    if not 50 <= args.dpi <= 2400:
        raise BadInput("--dpi must be between 50 and 2400")

    if args.dictionary not in ARUCO_DICTS:
        raise BadInput(f"unknown ArUco dictionary {args.dictionary!r}")
    try:
        ids = [int(x) for x in args.ids.split(",") if x.strip()]
    except ValueError:
        raise BadInput(f"--ids {args.ids!r}: give integers like 0,1") from None
    import cv2

    size = cv2.aruco.getPredefinedDictionary(ARUCO_DICTS[args.dictionary]).bytesList.shape[0]
    if not ids or any(i < 0 or i >= size for i in ids) or len(set(ids)) != len(ids):
        raise BadInput(f"--ids must be distinct ids in 0..{size - 1}")
    from vision.markers import write_sheet

    board = None
    if args.board:
        from vision.calibration import BoardSpec

        board = BoardSpec(kind=args.board, squares=(7, 5), square_mm=20.0)
    try:
        path = write_sheet(
            args.out, args.dictionary, ids, args.marker_mm, board=board, dpi=args.dpi
        )
    except (ValueError, OSError) as exc:
        raise BadInput(str(exc)) from None
    info = {
        "out": str(path),
        "dictionary": args.dictionary,
        "ids": ids,
        "marker_mm": args.marker_mm,
    }
    if args.json:
        print(json.dumps(info))
    else:
        print(f"wrote {path}", file=sys.stderr)
    return 0
