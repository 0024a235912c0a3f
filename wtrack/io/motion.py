"""The camera's rotation from the background: handheld and panning cameras.

A camera that turns about its centre (a handheld phone, a webcam on a pan-tilt head) sees the still background
move by a homography, ``H = K · ΔR · K⁻¹``. :class:`CameraRotation` follows corner features of the background
from frame to frame (OpenCV's pyramidal Lucas-Kanade; the people's boxes, from the frame's detections, are masked
out), fits the homography robustly (RANSAC), takes the nearest rotation and chains them: the orientation of each
frame's camera relative to the first one. The tracker then turns every frame's keypoints into the first frame's
camera (:attr:`wtrack.Detections.rotation`), so the world, its floor and the people's motion stay still while the
camera turns — a person standing still is still in the exports, and the floor found by the self-calibration holds
for the whole video.

What it does not model: a camera that moves (walks, rides): the background then moves by parallax as well, and the
rotation absorbs part of it. A frame where too few background features are followed (a cut, a blank wall, motion
blur) keeps the previous orientation and is counted in :attr:`CameraRotation.held`.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from ..camera import Camera
from ..types import Detections

WORK_WIDTH = 640
"""Images are followed at this width (pixels): corner tracking at half of 1280 px costs 6 ms a frame and still
resolves a tenth of a degree many times over."""


class CameraRotation:
    """Each frame's camera orientation relative to the first frame's, from the background's motion.

    Args:
        camera: the tracker's camera (its intrinsics turn pixel motion into angles; its distortion is undone).
        features: corners followed per frame.
        min_inliers: fewer background features agreeing on one rotation than this and the frame keeps the last
            orientation.
    Call it with each frame's BGR image and detections (in order); it returns the detections with ``rotation`` set.
    """

    def __init__(self, camera: Camera, *, features: int = 300, min_inliers: int = 40) -> None:
        self.camera, self.features, self.min_inliers = camera, int(features), int(min_inliers)
        self.rotation = np.eye(3)
        """The latest frame's orientation (x_frame = rotation @ x_first)."""
        self.held = 0
        """Frames whose rotation could not be measured (the previous one was kept)."""
        self.frames = 0
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (grey image, mask of the background)
        self._scale = 1.0

    def __call__(self, image: np.ndarray | None, det: Detections) -> Detections:
        if image is None:
            det.rotation = self.rotation.copy()
            return det
        grey, mask = self._prepare(image, det)
        if self._prev is not None:
            step = self._step(self._prev, grey)
            if step is None:
                self.held += 1
            else:
                self.rotation = _orthonormal(step @ self.rotation)
        self._prev = (grey, mask)
        self.frames += 1
        det.rotation = self.rotation.copy()
        return det

    def _prepare(self, image: np.ndarray, det: Detections) -> tuple[np.ndarray, np.ndarray]:
        h, w = image.shape[:2]
        self._scale = min(1.0, WORK_WIDTH / w)
        small = cv2.resize(image, None, fx=self._scale, fy=self._scale, interpolation=cv2.INTER_AREA)
        grey = small if small.ndim == 2 else cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        mask = np.full(grey.shape, 255, np.uint8)
        # The people move on their own: their boxes (with a margin for limbs the detector missed) are not background.
        for px, conf in zip(det.keypoints, det.confidence, strict=True):
            v = px[(conf > 0.1) & np.all(np.isfinite(px), axis=1)] * self._scale
            if len(v) < 2:
                continue
            (x0, y0), (x1, y1) = v.min(0), v.max(0)
            pad = 0.2 * max(y1 - y0, x1 - x0) + 4
            mask[max(int(y0 - pad), 0) : max(int(y1 + pad), 0), max(int(x0 - pad), 0) : max(int(x1 + pad), 0)] = 0
        return grey, mask

    def _step(self, prev: tuple[np.ndarray, np.ndarray], grey: np.ndarray) -> np.ndarray | None:
        """The rotation from the previous frame's camera to this one's, or None when not measurable."""
        pts = cv2.goodFeaturesToTrack(prev[0], self.features, 0.01, 8, mask=prev[1])
        if pts is None or len(pts) < self.min_inliers or prev[0].shape != grey.shape:
            return None
        nxt, ok, _ = cv2.calcOpticalFlowPyrLK(prev[0], grey, pts, None, winSize=(15, 15), maxLevel=3)
        ok = ok[:, 0] == 1
        if ok.sum() < self.min_inliers:
            return None
        cam = self.camera
        a = cam.undistort(pts[ok, 0].astype(np.float64) / self._scale)
        b = cam.undistort(nxt[ok, 0].astype(np.float64) / self._scale)
        H, inliers = cv2.findHomography(a, b, cv2.RANSAC, 1.5)
        if H is None or inliers is None or int(inliers.sum()) < self.min_inliers:
            return None
        K = cam.K
        return _orthonormal(np.linalg.inv(K) @ H @ K)


def _orthonormal(m: np.ndarray) -> np.ndarray:
    """The rotation nearest to ``m`` up to its scale, of either sign (a homography in normalised coordinates is ΔR up
    to a scale; scipy takes the nearest rotation of a positive multiple)."""
    return Rotation.from_matrix(m * np.sign(np.linalg.det(m))).as_matrix()
