"""Cameras: anything cv2.VideoCapture opens (index, device path, video file), or a directory
of images; frames carry host timestamps. SimCamera is the twin (frames from a function).

cam = Camera.open("0" | "/dev/video2" | "run.mp4" | "frames_dir/")
frame = cam.grab()  -> Frame(image (BGR ndarray), t (host monotonic s), index, meta)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from rig.devices import DeviceError

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class Frame:
    image: object
    t: float
    index: int
    meta: dict = field(default_factory=dict)


class Camera:
    def __init__(self, cap, source: str):
        self.cap = cap
        self.source = source
        self.index = 0

    @classmethod
    def open(cls, source: str | int):
        src = str(source)
        if Path(src).is_dir():
            return ImageDirCamera(src)
        import cv2

        arg: str | int = int(src) if src.isdigit() else src
        if isinstance(arg, str) and not Path(arg).exists():
            raise DeviceError(f"camera source {src} does not exist")
        cap = cv2.VideoCapture(arg)
        if not cap.isOpened():
            raise DeviceError(f"cannot open camera {src} (busy, or not a camera/video?)")
        return cls(cap, src)

    def grab(self) -> Frame:
        ok, image = self.cap.read()
        t = time.monotonic()
        if not ok or image is None:
            raise DeviceError(f"camera {self.source} gave no frame")
        self.index += 1
        return Frame(image, t, self.index)

    def describe(self) -> dict:
        import cv2

        return {
            "type": "camera",
            "source": self.source,
            "backend": "cv2.VideoCapture",
            "width": int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
        }

    def close(self) -> None:
        self.cap.release()


class ImageDirCamera:
    """Frames from a directory of images in name order (loops when it reaches the end)."""

    def __init__(self, directory: str, loop: bool = True):
        self.dir = Path(directory)
        self.files = sorted(p for p in self.dir.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.files:
            raise DeviceError(f"camera directory {directory} holds no images")
        self.loop = loop
        self.index = 0

    def grab(self) -> Frame:
        import cv2

        if self.index >= len(self.files) and not self.loop:
            raise DeviceError(f"camera directory {self.dir} has no more images")
        path = self.files[self.index % len(self.files)]
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise DeviceError(f"cannot read image {path}")
        self.index += 1
        return Frame(image, time.monotonic(), self.index, {"file": path.name})

    def describe(self) -> dict:
        return {
            "type": "camera",
            "source": str(self.dir),
            "backend": "image directory",
            "images": len(self.files),
        }

    def close(self) -> None:
        pass


class SimCamera:
    """A camera twin: `render(t) -> (image, meta)` draws the frame at host time t."""

    def __init__(self, render, description: dict | None = None):
        self.render = render
        self.description = description or {}
        self.index = 0
        self.unplugged = False

    def grab(self) -> Frame:
        if self.unplugged:
            raise DeviceError("camera disconnected")
        t = time.monotonic()
        image, meta = self.render(t)
        self.index += 1
        return Frame(image, t, self.index, meta)

    def describe(self) -> dict:
        return {"type": "camera", "backend": "simulated", **self.description}

    def close(self) -> None:
        pass
