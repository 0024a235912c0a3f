"""Preview video: reprojected skeletons coloured and labelled by id over the input (or a blank canvas) and, beside
the picture, a panel with a top view (the floor plane) and a side view of the 3D joints, each with a metre scale,
a legend of the ids shown, and the frame number and time.

MP4 previews are H.264 (yuv420p, ``+faststart``: browsers play them) through PyAV; ``.avi`` is Motion JPEG through
OpenCV. The panel sits beside the picture (the video is wider than the input) so that it never covers anyone;
``style="overlay"`` leaves it out (the input's size, skeletons only).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ..record import Recording
from .common import atomic_path

PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
           (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (220, 190, 255)]  # fmt: skip
STYLES = ("panel", "overlay")
"""Preview layouts: the picture with a panel beside it (default), or the picture alone."""
PANEL_BG = 24


def colour(track_id: int) -> tuple[int, int, int]:
    r, g, b = PALETTE[track_id % len(PALETTE)]
    return (b, g, r)


def _distorted(camera, px: np.ndarray) -> np.ndarray:
    """Pinhole pixels → pixels of the distorted image (for drawing over the input video)."""
    if camera.dist is None:
        return px
    return camera.project(camera.rays(px), distort=True)


def panel_width(height: int) -> int:
    """Width [px] of the side panel for a picture ``height`` px high (even, for yuv420p)."""
    return 2 * (max(200, height // 2) // 2)


class _Encoder:
    """Frames out to a video file: H.264 through PyAV for .mp4 (OpenCV's MPEG-4 Part 2 if PyAV is missing),
    Motion JPEG through OpenCV for .avi."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        self.size, self._av, self._cv = size, None, None
        if path.suffix.lower() == ".mp4":
            try:
                import av
            except ImportError:
                av = None
                print("wtrack: PyAV is not installed: the preview is MPEG-4 Part 2, which browsers do not play "
                      "(pip install av)", file=sys.stderr)  # fmt: skip
            if av is not None:
                self._container = av.open(str(path), mode="w", format="mp4", options={"movflags": "+faststart"})
                stream = self._container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1001))
                stream.width, stream.height = size
                stream.pix_fmt = "yuv420p"
                stream.options = {"crf": "23", "preset": "veryfast"}
                self._av, self._stream, self._frame = av, stream, av.VideoFrame
                return
        fourcc = cv2.VideoWriter_fourcc(*("mp4v" if path.suffix.lower() == ".mp4" else "MJPG"))
        self._cv = cv2.VideoWriter(str(path), fourcc, fps, size)
        if not self._cv.isOpened():
            raise ValueError(f"{path}: OpenCV cannot write a video here (try .mp4 or .avi)")

    def write(self, bgr: np.ndarray) -> None:
        if self._cv is not None:
            self._cv.write(bgr)
            return
        for packet in self._stream.encode(self._frame.from_ndarray(bgr, format="bgr24")):
            self._container.mux(packet)

    def close(self) -> None:
        if self._cv is not None:
            self._cv.release()
            return
        for packet in self._stream.encode():  # flush the encoder's delayed frames
            self._container.mux(packet)
        self._container.close()


class PreviewWriter:
    """Streams preview frames to an .mp4 (H.264) or .avi (atomically on close).

    Args:
        path: output video; recording: supplies skeleton, camera and fps; size: (width, height) [px] of the
        picture; style: ``panel`` (a panel beside the picture: top and side views, legend, frame number) or
        ``overlay`` (the picture alone).
    """

    def __init__(self, path: str | Path, recording: Recording, size: tuple[int, int], style: str = "panel") -> None:
        if style not in STYLES:
            raise ValueError(f"--preview-style {style}: choose from {', '.join(STYLES)}")
        self.path = Path(path)
        self.rec = recording
        self.style = style
        # Even sizes: H.264 in yuv420p halves the chroma both ways.
        self.size = (int(size[0]) + int(size[0]) % 2, int(size[1]) + int(size[1]) % 2)
        w, h = self.size
        self.frame_size = (w + panel_width(h), h) if style == "panel" else (w, h)
        self.picture = (0, 0, w, h)
        """Where the input picture lies in each frame: (x0, y0, x1, y1) [px]; the panel is right of x1."""
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        try:
            self._enc = _Encoder(self._tmp, recording.fps, self.frame_size)
        except BaseException as e:
            self._ctx.__exit__(type(e), e, None)
            raise
        self._bounds: tuple[np.ndarray, np.ndarray] | None = None
        self._n = 0

    def project(self, joints_cam: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
        """Joint pixels [J, 2] in the preview frame (the input picture's part) of camera-frame joints [J, 3];
        ``rotation`` [3, 3]: the frame's camera turned from the tracker's (:attr:`wtrack.Detections.rotation`)."""
        cam = self.rec.camera
        if rotation is not None:
            joints_cam = joints_cam @ np.asarray(rotation).T
        w, h = self.size
        return _distorted(cam, cam.project(joints_cam)) * [w / (cam.width or w), h / (cam.height or h)]

    def write(self, image: np.ndarray | None, states, frame_index: int | None = None,
              rotation: np.ndarray | None = None) -> None:  # fmt: skip
        """Draw one frame and append it to the video (see :meth:`render`)."""
        self._enc.write(self.render(image, states, self._n if frame_index is None else frame_index, rotation))
        self._n += 1

    def render(self, image: np.ndarray | None, states, frame_index: int,
               rotation: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
        """One preview frame, BGR [H, W, 3]: ``image`` (BGR, or None for a blank canvas) with the tracker's states
        of input frame ``frame_index`` drawn over it, and the panel beside it."""
        w, h = self.size
        canvas = np.full((h, self.frame_size[0], 3), PANEL_BG, np.uint8)
        canvas[:, :w] = 32 if image is None else cv2.resize(image, self.size)
        picture = canvas[:, :w]  # drawing on the picture cannot spill onto the panel
        skel = self.rec.skeleton
        A, b = self.rec.stage_transform()
        worlds = []
        for s in states:
            col = colour(s.id)
            px = self.project(s.joints_cam, rotation)
            thick = 2 if s.status.value != "lost" else 1
            for j in range(1, skel.joint_count):
                p, q = px[skel.joint_parent[j]], px[j]
                if np.all(np.isfinite([p, q])) and np.all(np.abs([p, q]) < 1e6):
                    cv2.line(picture, tuple(int(v) for v in p), tuple(int(v) for v in q), col, thick, cv2.LINE_AA)
            cam = self.rec.camera
            kp = _distorted(cam, s.keypoints_2d) * [w / (cam.width or w), h / (cam.height or h)]
            for u, v in kp:
                if np.isfinite(u) and np.isfinite(v) and abs(u) < 1e6 and abs(v) < 1e6:
                    cv2.circle(picture, (int(u), int(v)), 2, col, -1, cv2.LINE_AA)
            top = px[np.argmin(np.where(np.isfinite(px[:, 1]), px[:, 1], np.inf))]
            if np.all(np.isfinite(top)) and np.all(np.abs(top) < 1e6):
                cv2.putText(picture, f"{s.id}", (int(top[0]) - 6, int(top[1]) - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.6,
                            col, 2, cv2.LINE_AA)  # fmt: skip
            worlds.append((s.id, s.joints_cam @ A.T + b, s.status.value == "lost"))
        if self.style == "panel":
            self._panel(canvas[:, w:], worlds, frame_index)
        return canvas

    def _panel(self, panel: np.ndarray, worlds, frame_index: int) -> None:
        """Top view (x right, y away from the camera up the panel), side view (y, the depth, right; z up), each with
        a 1 m bar; the ids shown; the frame number and time."""
        ph, pw = panel.shape[:2]
        if self._bounds is None and worlds:
            pts = np.concatenate([p for _, p, _ in worlds])
            self._bounds = (pts.min(0) - 1.0, pts.max(0) + 1.0)
        lo, hi = self._bounds if self._bounds is not None else (np.array([-3.0, 0, 0]), np.array([3.0, 10, 2]))
        span = max(float(np.max(hi[:2] - lo[:2])), 1.0)
        legend_h = 64
        side = max(40, min(pw - 16, (ph - legend_h - 24) // 2))
        font = cv2.FONT_HERSHEY_SIMPLEX
        for k, (name, ax0, ax1) in enumerate((("top", 0, 1), ("side", 1, 2))):
            x0, y0 = (pw - side) // 2, 8 + k * (side + 8)
            cv2.rectangle(panel, (x0, y0), (x0 + side - 1, y0 + side - 1), (90, 90, 90), 1)
            cv2.putText(panel, name, (x0 + 4, y0 + 14), font, 0.4, (220, 220, 220), 1, cv2.LINE_AA)
            scale = side / span  # px per metre
            bar = max(int(round(scale)), 1)
            bx, by = x0 + side - 8 - bar, y0 + side - 8
            cv2.line(panel, (bx, by), (bx + bar, by), (220, 220, 220), 2)
            cv2.putText(panel, "1 m", (bx, by - 5), font, 0.35, (220, 220, 220), 1, cv2.LINE_AA)
            for tid, pts, lost in worlds:
                u = (pts[:, ax0] - lo[ax0]) * scale
                v = side - (pts[:, ax1] - lo[ax1]) * scale
                for uu, vv in zip(u, v, strict=True):
                    if 1 <= uu < side - 1 and 1 <= vv < side - 1:
                        cv2.circle(panel, (x0 + int(uu), y0 + int(vv)), 1 if lost else 2, colour(tid), -1)
        y = 8 + 2 * (side + 8) + 4
        t = frame_index / self.rec.fps
        cv2.putText(panel, f"frame {frame_index}  {t:6.2f} s", (8, y + 12), font, 0.45, (230, 230, 230), 1,
                    cv2.LINE_AA)  # fmt: skip
        x, y = 8, y + 22
        for tid, _, lost in sorted(worlds, key=lambda w: w[0]):
            label = f"{tid}" + ("?" if lost else "")
            tw = cv2.getTextSize(label, font, 0.45, 1)[0][0]
            if x + 14 + tw > pw - 4:
                x, y = 8, y + 18
            if y + 14 > ph:
                break
            cv2.rectangle(panel, (x, y), (x + 10, y + 10), colour(tid), -1)
            cv2.putText(panel, label, (x + 14, y + 10), font, 0.45, (230, 230, 230), 1, cv2.LINE_AA)
            x += 14 + tw + 12

    def close(self) -> None:
        """Finish the video and move it under its final name."""
        self._enc.close()
        self._ctx.__exit__(None, None, None)

    def abort(self) -> None:
        """Drop the partial video (nothing is left under the final name)."""
        try:
            self._enc.close()
        except Exception:  # noqa: BLE001 (the partial file is removed anyway)
            pass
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
    style: str = "panel",
) -> Path:
    """Render a whole recording (the states of each frame) into a preview video (see :class:`PreviewWriter`)."""
    cam = recording.camera
    size = size or (cam.width or 1280, cam.height or 720)
    writer = PreviewWriter(path, recording, size, style)
    try:
        for f in recording.frame_indices:
            writer.write(image_source(f) if image_source else None, states_by_frame.get(f, []), f)
    except BaseException:
        writer.abort()
        raise
    writer.close()
    return Path(path)
