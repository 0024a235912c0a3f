"""Frame sources through OpenCV: a video file, a folder of images, or a webcam index."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

IMAGE_EXTENSIONS = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


class FrameSource:
    """Frames (BGR uint8) with their 0-based indices.

    Attributes:
        width, height: frame size [px]; fps: frame rate (None when unknown); count: frames (None when unknown).
    """

    def __init__(self, spec: str | int | Path) -> None:
        self.spec = spec
        self._files: list[Path] | None = None
        self._cap = None
        s = str(spec)
        if isinstance(spec, int) or s.isdigit():
            self.kind = "webcam"
            self._cap = cv2.VideoCapture(int(s))
            if not self._cap.isOpened():
                raise ValueError(f"webcam {s}: cannot be opened (no such camera, or it is busy)")
            self.fps = self._cap.get(cv2.CAP_PROP_FPS) or None
            self.count = None
        else:
            p = Path(s)
            if not p.exists():
                raise ValueError(f"{p}: no such file or folder")
            if p.is_dir():
                self.kind = "images"
                self._files = sorted((f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS), key=_natural)
                if not self._files:
                    raise ValueError(f"{p}: holds no images ({', '.join(sorted(IMAGE_EXTENSIONS))})")
                first = cv2.imread(str(self._files[0]))
                if first is None:
                    raise ValueError(f"{self._files[0]}: OpenCV cannot read this image")
                self.height, self.width = first.shape[:2]
                self.fps, self.count = None, len(self._files)
                return
            self.kind = "video"
            self._cap = cv2.VideoCapture(str(p))
            ok = self._cap.isOpened()
            frame = self._cap.read()[1] if ok else None
            if frame is None:
                raise ValueError(f"{p}: OpenCV cannot open or decode this video")
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            fps = self._cap.get(cv2.CAP_PROP_FPS)
            self.fps = float(fps) if fps and np.isfinite(fps) and fps > 0 else None
            n = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
            self.count = n if n > 0 else None
        ok, frame = (True, None)
        w = int(self._cap.get(cv2.CAP_PROP_FRAME_WIDTH))
        h = int(self._cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self.width, self.height = w, h

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        if self._files is not None:
            for i, f in enumerate(self._files):
                img = cv2.imread(str(f))
                if img is None:
                    raise ValueError(f"{f}: OpenCV cannot read this image")
                yield i, img
            return
        i = 0
        while True:
            ok, img = self._cap.read()
            if not ok or img is None:
                break
            yield i, img
            i += 1

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()


def _natural(p: Path):
    import re

    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.name)]
