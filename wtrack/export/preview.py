"""Preview video: reprojected skeletons coloured and labelled by id over the input (or a blank canvas), with a
small top view (floor plane) and side view of the 3D joints."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from ..record import Recording
from .common import atomic_path

PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (220, 190, 255)]  # fmt: skip


def colour(track_id: int) -> tuple[int, int, int]:
    r, g, b = PALETTE[track_id % len(PALETTE)]
    return (b, g, r)


def _distorted(camera, px: np.ndarray) -> np.ndarray:
    """Pinhole pixels → pixels of the distorted image (for drawing over the input video)."""
    if camera.dist is None:
        return px
    return camera.project(camera.rays(px), distort=True)


class PreviewWriter:
    """Streams preview frames to an .mp4/.avi (atomically on close).

    Args:
        path: output video; recording: supplies skeleton, camera and fps; size: (width, height) [px].
    """

    def __init__(self, path: str | Path, recording: Recording, size: tuple[int, int]) -> None:
        self.path = Path(path)
        self.rec = recording
        self.size = (int(size[0]), int(size[1]))
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        fourcc = cv2.VideoWriter_fourcc(*("mp4v" if self.path.suffix.lower() != ".avi" else "MJPG"))
        self._writer = cv2.VideoWriter(str(self._tmp), fourcc, recording.fps, self.size)
        if not self._writer.isOpened():
            self._ctx.__exit__(RuntimeError, RuntimeError("cannot open"), None)
            raise ValueError(f"{self.path}: OpenCV cannot write a video here (try .mp4 or .avi)")
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None

    def write(self, image: np.ndarray | None, states) -> None:
        """Draw one frame: ``image`` (BGR, or None for a blank canvas) and the tracker's states of that frame."""
        w, h = self.size
        canvas = np.full((h, w, 3), 32, np.uint8) if image is None else cv2.resize(image, self.size)
        skel, cam = self.rec.skeleton, self.rec.camera
        sx = w / (cam.width or w)
        sy = h / (cam.height or h)
        A, b = self.rec.stage_transform()
        worlds = []
        for s in states:
            col = colour(s.id)
            px = _distorted(cam, cam.project(s.joints_cam)) * [sx, sy]
            thick = 2 if s.status.value != "lost" else 1
            for j in range(1, skel.joint_count):
                p, q = px[skel.joint_parent[j]], px[j]
                if np.all(np.isfinite([p, q])):
                    cv2.line(canvas, tuple(int(v) for v in p), tuple(int(v) for v in q), col, thick, cv2.LINE_AA)
            kp = _distorted(cam, s.keypoints_2d) * [sx, sy]
            for u, v in kp:
                if np.isfinite(u) and np.isfinite(v):
                    cv2.circle(canvas, (int(u), int(v)), 2, col, -1, cv2.LINE_AA)
            top = px[np.argmin(px[:, 1])]
            if np.all(np.isfinite(top)):
                cv2.putText(canvas, f"{s.id}", (int(top[0]) - 6, int(top[1]) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                            col, 2, cv2.LINE_AA)  # fmt: skip
            worlds.append((s.id, s.joints_cam @ A.T + b))
        self._insets(canvas, worlds)
        self._writer.write(canvas)

    def _insets(self, canvas: np.ndarray, worlds) -> None:
        h, w = canvas.shape[:2]
        side = max(80, min(w, h) // 4)
        if self._bounds is None and worlds:
            pts = np.concatenate([p for _, p in worlds])
            lo, hi = pts.min(0) - 1.0, pts.max(0) + 1.0
            self._bounds = (lo, hi)
        lo, hi = self._bounds if self._bounds is not None else (np.array([-3, 0, 0.0]), np.array([3, 10, 2.0]))
        span = max(float(np.max(hi[:2] - lo[:2])), 1.0)
        for panel, (ax0, ax1, flip) in enumerate(((0, 1, True), (1, 2, True))):
            x0, y0 = w - side * (2 - panel) - 8 * (2 - panel), 8
            roi = canvas[y0 : y0 + side, x0 : x0 + side]
            roi[:] = (roi * 0.3).astype(np.uint8)
            cv2.rectangle(canvas, (x0, y0), (x0 + side - 1, y0 + side - 1), (200, 200, 200), 1)
            cv2.putText(canvas, "top" if panel == 0 else "side", (x0 + 4, y0 + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (220, 220, 220), 1, cv2.LINE_AA)  # fmt: skip
            for tid, pts in worlds:
                u = (pts[:, ax0] - lo[ax0]) / span * side
                v = (pts[:, ax1] - lo[ax1]) / span * side
                if flip:
                    v = side - v
                for uu, vv in zip(u, v, strict=True):
                    if 0 <= uu < side and 0 <= vv < side:
                        cv2.circle(canvas, (x0 + int(uu), y0 + int(vv)), 1, colour(tid), -1)

    def close(self) -> None:
        """Finish the video and move it under its final name."""
        self._writer.release()
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the partial video (nothing is left under the final name)."""
        self._writer.release()
        try:
            self._ctx.__exit__(RuntimeError, RuntimeError("aborted"), None)
        except RuntimeError:
            pass


def to_preview(
    recording: Recording,
    states_by_frame: dict[int, list],
    path: str | Path,
    *,
    image_source: Callable[[int], np.ndarray | None] | None = None,
    size: tuple[int, int] | None = None,
) -> Path:
    """Render a whole recording (the states of each frame) into a preview video."""
    cam = recording.camera
    size = size or (cam.width or 1280, cam.height or 720)
    writer = PreviewWriter(path, recording, size)
    try:
        for f in recording.frame_indices:
            writer.write(image_source(f) if image_source else None, states_by_frame.get(f, []))
    except BaseException:
        writer.abort()
        raise
    writer.close()
    return Path(path)
