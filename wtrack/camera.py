"""The camera: pinhole intrinsics, OpenCV distortion, optional world→camera extrinsics (world Z up, floor z = 0).

Camera frame: OpenCV (x right, y down, z forward). ``x_cam = R @ x_world + t``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .files import load_json
from .kernels.projection import DEPTH_MIN

MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1.0e7
"""Focal lengths [px] a camera may have (a 1e-300 or 1e308 px focal length is a broken file, not a lens)."""
MAX_IMAGE_PX = 1.0e5
"""The largest image side [px], and the farthest a principal point may lie from the origin."""
DEFAULT_FOV_DEG = 60.0
"""Horizontal field of view assumed when no camera is given (typical of webcams and phone main cameras)."""


@dataclass
class Camera:
    """A calibrated camera.

    Attributes:
        fx, fy: focal lengths [px]; cx, cy: principal point [px].
        width, height: image size [px], or None when unknown.
        dist: OpenCV distortion (k1, k2, p1, p2[, k3[, ...]]), or None.
        R: world→camera rotation, shape [3, 3], or None; t: world→camera translation [m], shape [3], or None.
        sources: where each field came from when not all were given ({"fx": "estimated", "R": "estimated", ...});
            None for a camera given in full. estimate: the self-calibration's report (heights, angles, their
            uncertainty), or None.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None
    dist: np.ndarray | None = None
    R: np.ndarray | None = None
    t: np.ndarray | None = None
    sources: dict | None = None
    estimate: dict | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            number = isinstance(v, (int, float, np.floating, np.integer)) and not isinstance(v, (bool, np.bool_))
            if not number or not math.isfinite(v):
                raise ValueError(f"camera: {name} must be a finite number, got {v!r}")
            setattr(self, name, float(v))
        if not (MIN_FOCAL_PX <= self.fx <= MAX_FOCAL_PX and MIN_FOCAL_PX <= self.fy <= MAX_FOCAL_PX):
            raise ValueError(f"camera: fx and fy must be focal lengths of {MIN_FOCAL_PX:g} to {MAX_FOCAL_PX:g} px, "
                             f"got fx={self.fx:g}, fy={self.fy:g}")  # fmt: skip
        if max(abs(self.cx), abs(self.cy)) > MAX_IMAGE_PX:
            raise ValueError(
                f"camera: cx and cy must lie within {MAX_IMAGE_PX:g} px, got cx={self.cx:g}, cy={self.cy:g}"
            )
        for name in ("width", "height"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                    raise ValueError(f"camera: {name} must be a positive integer, got {v!r}")
                if not math.isfinite(v) or not float(v).is_integer() or not 0 < v <= MAX_IMAGE_PX:
                    raise ValueError(f"camera: {name} must be a positive integer up to {MAX_IMAGE_PX:g}, got {v!r}")
                setattr(self, name, int(v))
        for name in ("dist", "R", "t"):
            if getattr(self, name) is not None and not _all_numbers(getattr(self, name)):
                raise ValueError(f"camera: {name} must hold numbers only, got {getattr(self, name)!r:.80}")
        if self.dist is not None:
            d = np.asarray(self.dist, dtype=np.float64).reshape(-1)
            if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
                raise ValueError(f"camera: dist must hold 4, 5, 8, 12 or 14 finite OpenCV coefficients, got {d.size}")
            self.dist = None if not np.any(d) else d
        if (self.R is None) != (self.t is None):
            raise ValueError("camera: give both R and t (world→camera) or neither")
        if self.R is not None:
            R = np.asarray(self.R, dtype=np.float64)
            if R.shape != (3, 3) or not np.all(np.isfinite(R)):
                raise ValueError(f"camera: R must be a 3×3 matrix, got shape {R.shape}")
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or abs(np.linalg.det(R) - 1.0) > 1e-3:
                raise ValueError("camera: R is not a rotation matrix (R·Rᵀ ≠ I or det(R) ≠ 1)")
            t = np.asarray(self.t, dtype=np.float64).reshape(-1)
            if t.shape != (3,) or not np.all(np.isfinite(t)):
                raise ValueError(f"camera: t must be 3 finite numbers [m], got {self.t!r}")
            self.R, self.t = R, t

    # ---- constructors ----------------------------------------------------------------------------------------
    @classmethod
    def from_fov(cls, width: int, height: int, fov_deg: float = DEFAULT_FOV_DEG, **kw) -> Camera:
        """Square pixels, principal point at the centre, focal length from the horizontal field of view [deg]."""
        if not (0.0 < fov_deg < 180.0):
            raise ValueError(f"camera: field of view must be in (0, 180) degrees, got {fov_deg}")
        f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
        return cls(f, f, width / 2.0, height / 2.0, width, height, **kw)

    @classmethod
    def from_dict(cls, doc: dict, source: str = "camera") -> Camera:
        """From a camera.json object: width, height, fx, fy, cx, cy, optional dist, R, t."""
        if not isinstance(doc, dict):
            raise ValueError(f"{source}: expected a JSON object")
        missing = [k for k in ("fx", "fy", "cx", "cy") if k not in doc]
        if missing:
            raise ValueError(f"{source}: missing field(s) {', '.join(missing)}")
        try:
            return cls(
                fx=doc["fx"],
                fy=doc["fy"],
                cx=doc["cx"],
                cy=doc["cy"],
                width=doc.get("width"),
                height=doc.get("height"),
                dist=doc.get("dist"),
                R=doc.get("R"),
                t=doc.get("t"),
            )
        except (ValueError, TypeError) as e:
            raise ValueError(f"{source}: {e}".replace(": camera:", ":")) from None

    @classmethod
    def load(cls, path: str | Path) -> Camera:
        """Read a camera.json file (see DESIGN/README for the fields)."""
        p = Path(path)
        return cls.from_dict(load_json(p, "camera file"), str(p))

    def to_dict(self) -> dict:
        d = {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy}
        if self.dist is not None:
            d["dist"] = self.dist.tolist()
        if self.R is not None:
            d["R"] = self.R.tolist()
            d["t"] = self.t.tolist()
        if self.sources:
            d["estimated"] = any(v == "estimated" for v in self.sources.values())
            d["sources"] = dict(self.sources)
        if self.estimate:
            d["estimate"] = dict(self.estimate)
        return d

    # ---- geometry --------------------------------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        """Intrinsic matrix, shape [3, 3]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def intrinsics(self) -> np.ndarray:
        """(fx, fy, cx, cy) [px], shape [4]."""
        return np.array([self.fx, self.fy, self.cx, self.cy])

    @property
    def focal(self) -> float:
        """Mean focal length [px]."""
        return 0.5 * (self.fx + self.fy)

    @property
    def has_extrinsics(self) -> bool:
        return self.R is not None

    @property
    def up_cam(self) -> np.ndarray:
        """World up (+Z) in the camera frame; −y (image up) when there are no extrinsics."""
        return self.R[:, 2].copy() if self.R is not None else np.array([0.0, -1.0, 0.0])

    @property
    def center_world(self) -> np.ndarray:
        """Camera centre in the world frame [m]."""
        return -self.R.T @ self.t if self.R is not None else np.zeros(3)

    def world_to_cam(self, x: np.ndarray) -> np.ndarray:
        """[..., 3] world points → camera frame (identity without extrinsics)."""
        x = np.asarray(x, dtype=np.float64)
        return x if self.R is None else x @ self.R.T + self.t

    def cam_to_world(self, x: np.ndarray) -> np.ndarray:
        """[..., 3] camera-frame points → world frame (identity without extrinsics)."""
        x = np.asarray(x, dtype=np.float64)
        return x if self.R is None else (x - self.t) @ self.R

    def project(self, x_cam: np.ndarray, distort: bool = False) -> np.ndarray:
        """[..., 3] camera-frame points → [..., 2] pixels (pinhole; with the lens distortion if ``distort``)."""
        x = np.asarray(x_cam, dtype=np.float64)
        if distort and self.dist is not None:
            flat = x.reshape(-1, 3)
            px, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), self.K, self.dist)
            return px.reshape(*x.shape[:-1], 2)
        z = np.maximum(x[..., 2], DEPTH_MIN)  # the kernels' clamp: one projection everywhere
        return np.stack([self.fx * x[..., 0] / z + self.cx, self.fy * x[..., 1] / z + self.cy], axis=-1)

    def undistort(self, px: np.ndarray) -> np.ndarray:
        """[..., 2] distorted pixels → the pinhole pixels the fit uses (a no-op without distortion)."""
        px = np.asarray(px, dtype=np.float64)
        if self.dist is None or px.size == 0:
            return px
        flat = px.reshape(-1, 1, 2)
        und = cv2.undistortPoints(flat, self.K, self.dist, P=self.K)
        return und.reshape(px.shape)

    def rays(self, px: np.ndarray) -> np.ndarray:
        """Camera-frame viewing directions (z = 1) of [..., 2] pinhole pixels, shape [..., 3]."""
        px = np.asarray(px, dtype=np.float64)
        return np.stack(
            [(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy, np.ones(px.shape[:-1])], -1
        )

    def unrotate(self, px: np.ndarray, rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pinhole pixels [..., 2] seen by this camera turned by ``rotation`` (x_turned = rotation @ x) → the pixels
        of the same viewing rays in this camera, and a mask of those in front of it (a homography: exact for a
        camera turning about its centre)."""
        rays = self.rays(px) @ np.asarray(rotation, dtype=np.float64)  # rotation.T @ ray, row-wise
        ahead = rays[..., 2] > 1e-6
        z = np.where(ahead, rays[..., 2], 1.0)
        out = np.stack([self.fx * rays[..., 0] / z + self.cx, self.fy * rays[..., 1] / z + self.cy], axis=-1)
        return out, ahead

    def in_image(self, px: np.ndarray) -> np.ndarray:
        """Mask of [..., 2] pixels inside the image (all True when the size is unknown)."""
        px = np.asarray(px)
        if self.width is None or self.height is None:
            return np.ones(px.shape[:-1], dtype=bool)
        return (px[..., 0] >= 0) & (px[..., 0] < self.width) & (px[..., 1] >= 0) & (px[..., 1] < self.height)


def _all_numbers(value) -> bool:
    """Whether ``value`` (nested lists or an array) holds only real numbers — no booleans (JSON ``true`` would
    otherwise pass as 1.0), strings or nulls."""
    if isinstance(value, np.ndarray):
        return value.dtype.kind in "iuf"
    if isinstance(value, (list, tuple)):
        return all(_all_numbers(v) for v in value)
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """World→camera (R, t) of an OpenCV camera at ``eye`` looking at ``target`` (world Z up)."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye
