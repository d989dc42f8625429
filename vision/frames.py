"""Frames from image files, folders of images and videos; overlays of results."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}
VIDEO_EXT = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".webm", ".mpg", ".mpeg"}


def expand_inputs(paths) -> list[tuple[Path, str]]:
    """[(path, "image"|"video")], folders expanded (sorted). Raises ValueError."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXT | VIDEO_EXT)
            if not files:
                raise ValueError(f"{p}: no images or videos in this folder")
            out += [(f, "video" if f.suffix.lower() in VIDEO_EXT else "image") for f in files]
        elif p.is_file():
            kind = "video" if p.suffix.lower() in VIDEO_EXT else "image"
            out.append((p, kind))
        else:
            raise ValueError(f"{p}: no such file or folder")
    return out


def read_image(path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: not an image OpenCV can read")
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def iter_frames(
    paths,
) -> Iterator[tuple[str, int | None, float | None, np.ndarray | None, str | None]]:
    """Yield (file, frame index or None, video time s or None, image or None, error)."""
    for path, kind in expand_inputs(paths):
        if kind == "image":
            try:
                yield str(path), None, None, read_image(path), None
            except ValueError as exc:
                yield str(path), None, None, None, str(exc)
            continue
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            yield str(path), None, None, None, f"{path}: not a video OpenCV can open"
            continue
        fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
        i = 0
        try:
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if fps <= 0 else i / fps
                yield str(path), i, float(t), frame, None
                i += 1
        finally:
            cap.release()
        if i == 0:
            yield str(path), None, None, None, f"{path}: video has no readable frames"


def draw_overlay(image: np.ndarray, result) -> np.ndarray:
    """A colour copy of image with the markers, centerline and angle drawn on it."""
    if image.ndim == 2:
        out = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    else:
        out = image[..., :3].copy()
    h, w = out.shape[:2]
    s = max(1, int(round(max(h, w) / 900)))
    for pose, colour in ((result.base, (255, 160, 0)), (result.tip, (0, 200, 255))):
        if pose is None:
            continue
        c = np.array(pose.corners_px)
        cv2.polylines(out, [np.round(c * 16).astype(np.int32)], True, colour, s, cv2.LINE_AA, 4)
        cx, cy = pose.center_px
        a = math.radians(pose.angle_deg)
        L = pose.side_px
        p1 = (int(cx), int(cy))
        p2 = (int(cx - L * math.sin(a)), int(cy - L * math.cos(a)))
        cv2.arrowedLine(out, p1, p2, colour, s, cv2.LINE_AA, tipLength=0.2)
    if result.centerline_px:
        cl = np.array(result.centerline_px)
        cv2.polylines(
            out, [np.round(cl * 16).astype(np.int32)], False, (0, 255, 0), s, cv2.LINE_AA, 4
        )
    for e in result.ends_px or []:
        e = np.array(e)
        cv2.line(
            out,
            tuple(np.round(e[0]).astype(int)),
            tuple(np.round(e[1]).astype(int)),
            (0, 0, 255),
            s,
            cv2.LINE_AA,
        )
    if result.ok:
        text = f"{result.method}: {result.signed_angle_deg:+.2f} deg"
        colour = (0, 255, 0)
    else:
        text = f"{result.method}: no result ({result.error})"
        colour = (0, 0, 255)
    cv2.putText(
        out,
        text,
        (10 * s, 30 * s),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.8 * s,
        (0, 0, 0),
        4 * s,
        cv2.LINE_AA,
    )
    cv2.putText(
        out, text, (10 * s, 30 * s), cv2.FONT_HERSHEY_SIMPLEX, 0.8 * s, colour, 2 * s, cv2.LINE_AA
    )
    return out
