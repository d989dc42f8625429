"""Camera calibration from views of a ChArUco board or a chessboard (OpenCV)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vision.measure import CameraCalibration, to_gray
from vision.synth import aruco_dictionary


@dataclass
class BoardSpec:
    kind: str = "charuco"  # "charuco" | "chessboard"
    squares: tuple[int, int] = (7, 5)  # squares across, down
    square_mm: float = 20.0
    marker_mm: float = 15.0  # charuco only
    dictionary: str = "DICT_5X5_100"  # charuco only

    def __post_init__(self):
        if self.kind not in ("charuco", "chessboard"):
            raise ValueError(f"unknown board {self.kind!r} (charuco or chessboard)")
        if min(self.squares) < 3:
            raise ValueError("a board needs at least 3 x 3 squares")
        if self.kind == "charuco" and not 0 < self.marker_mm < self.square_mm:
            raise ValueError("marker_mm must be between 0 and square_mm")

    def board(self):
        """The cv2.aruco.CharucoBoard, or ("chessboard", squares, square_mm)."""
        if self.kind == "chessboard":
            return ("chessboard", tuple(self.squares), self.square_mm)
        return cv2.aruco.CharucoBoard(
            tuple(self.squares), self.square_mm, self.marker_mm, aruco_dictionary(self.dictionary)
        )

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "squares": list(self.squares),
            "square_mm": self.square_mm,
            "marker_mm": self.marker_mm if self.kind == "charuco" else None,
            "dictionary": self.dictionary if self.kind == "charuco" else None,
        }


def find_board(gray: np.ndarray, spec: BoardSpec, board=None):
    """(object points (N,3), image points (N,2)) of one view, or None."""
    board = board if board is not None else spec.board()
    if spec.kind == "chessboard":
        cols, rows = spec.squares
        pattern = (cols - 1, rows - 1)
        ok, corners = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not ok:
            return None
        grid = np.zeros((pattern[0] * pattern[1], 3), np.float32)
        grid[:, :2] = np.indices(pattern).T.reshape(-1, 2) * spec.square_mm
        grid[:, :2] += spec.square_mm  # inner corners start one square in
        return grid, corners.reshape(-1, 2)
    det = cv2.aruco.CharucoDetector(board)
    ch_corners, ch_ids, _, _ = det.detectBoard(gray)
    if ch_ids is None or len(ch_ids) < 6:
        return None
    obj, img = board.matchImagePoints(ch_corners, ch_ids)
    if obj is None or len(obj) < 6:
        return None
    return obj.reshape(-1, 3).astype(np.float32), img.reshape(-1, 2).astype(np.float32)


def calibrate_camera(images, spec: BoardSpec | None = None, names=None):
    """Calibrate from images (arrays). Returns (CameraCalibration, report dict).

    Raises ValueError when too few views show the board."""
    spec = spec or BoardSpec()
    board = spec.board()
    obj_pts, img_pts, used, skipped = [], [], [], []
    size = None
    for i, im in enumerate(images):
        name = names[i] if names else str(i)
        gray = to_gray(im)
        if size is None:
            size = (gray.shape[1], gray.shape[0])
        elif (gray.shape[1], gray.shape[0]) != size:
            raise ValueError(f"{name}: image size differs from the first image")
        found = find_board(gray, spec, board)
        if found is None:
            skipped.append(name)
            continue
        obj_pts.append(found[0])
        img_pts.append(found[1])
        used.append(name)
    if len(obj_pts) < 4:
        raise ValueError(f"the board was found in {len(obj_pts)} image(s); need at least 4")
    flags = 0
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        obj_pts, img_pts, size, None, None, flags=flags
    )
    per_view = []
    for o, p, r, t in zip(obj_pts, img_pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, k, dist)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - p) ** 2, 1)))))
    cal = CameraCalibration(k, dist.ravel(), size, float(rms))
    report = {
        "rms_px": float(rms),
        "images_used": used,
        "images_skipped": skipped,
        "per_view_rms_px": per_view,
        "board": spec.to_dict(),
    }
    return cal, report


def save_camera(path, cal: CameraCalibration, report: dict | None = None) -> Path:
    doc = cal.to_dict()
    if report:
        doc.update({k: v for k, v in report.items() if k != "rms_px"})
    path = Path(path)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def synthetic_views(camera, spec: BoardSpec | None = None, count: int = 12, seed: int = 0):
    """Rendered views of the board under camera (for tests and the benchmark)."""
    from vision.synth import board_pose, render_board

    spec = spec or BoardSpec()
    board = spec.board()
    size_mm = (spec.squares[0] * spec.square_mm, spec.squares[1] * spec.square_mm)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        rvec, tvec = board_pose(rng, camera, size_mm)
        out.append(render_board(board, camera, rvec, tvec, seed=seed * 1000 + i))
    return out
