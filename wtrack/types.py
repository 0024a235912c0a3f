"""The tracker's public data types: per-frame detections in, per-person states out."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class TrackStatus(str, Enum):
    """Lifecycle of a track: ``new`` on its first reported frame (once confirmed: see
    ``TrackerConfig.confirm_frames``), ``tracked`` while matched, ``lost`` while unmatched."""

    NEW = "new"
    TRACKED = "tracked"
    LOST = "lost"


@dataclass
class Detections:
    """2D keypoint candidates of one frame, in any order (the order and count change from frame to frame).

    Attributes:
        keypoints: pixel coordinates (x right, y down) of each candidate's keypoints, shape [N, K, 2].
        confidence: detector confidence per keypoint in [0, 1], 0 for missing, shape [N, K].
        layout: the keypoint layout name (``coco17``, ``body25``, ``halpe26``, ``coco18``, or an object layout).
        score: optional per-candidate score in [0, 1], shape [N]; the mean keypoint confidence when absent.
        size: optional per-candidate object size [m] (a human's height) given by the caller, shape [N].
        index: the input's frame number (0-based), carried to the output.
        appearance: optional per-candidate appearance descriptors, shape [N, F] (:func:`wtrack.appearance.describe`:
            colour histograms of torso and legs), used by association and re-identification when present.
        rotation: optional orientation of the camera at this frame relative to the tracker's camera, shape [3, 3]
            (a point x in the tracker's camera frame is ``rotation @ x`` in this frame's): a camera that pans or
            tilts about its centre (:class:`wtrack.io.motion.CameraRotation` measures it from the background).
            The keypoints are turned into the tracker's camera before fitting, so the world, its floor and the
            people's motion stay still while the camera turns.
    """

    keypoints: np.ndarray
    confidence: np.ndarray
    layout: str = "coco17"
    score: np.ndarray | None = None
    size: np.ndarray | None = None
    index: int | None = None
    appearance: np.ndarray | None = None
    rotation: np.ndarray | None = None

    def __post_init__(self) -> None:
        kp = np.asarray(self.keypoints, dtype=np.float64)
        if kp.size == 0:
            kp = kp.reshape(0, kp.shape[1] if kp.ndim == 3 else 0, 2)
        if kp.ndim != 3 or kp.shape[2] != 2:
            raise ValueError(f"keypoints must have shape [N, K, 2], got {kp.shape}")
        conf = np.asarray(self.confidence, dtype=np.float64)
        if conf.size == 0 and kp.shape[0] == 0:
            conf = conf.reshape(0, kp.shape[1])
        if conf.shape != kp.shape[:2]:
            raise ValueError(f"confidence must have shape {kp.shape[:2]} (N, K), got {conf.shape}")
        self.keypoints, self.confidence = kp, conf
        for name in ("score", "size"):
            v = getattr(self, name)
            if v is not None:
                v = np.asarray(v, dtype=np.float64).reshape(-1)
                if v.shape != (kp.shape[0],):
                    raise ValueError(f"{name} must have shape [{kp.shape[0]}], got {v.shape}")
                setattr(self, name, v)
        if self.appearance is not None:
            a = np.asarray(self.appearance, dtype=np.float64)
            if a.ndim != 2 or a.shape[0] != kp.shape[0]:
                raise ValueError(f"appearance must have shape [{kp.shape[0]}, F], got {a.shape}")
            self.appearance = a
        if self.rotation is not None:
            r = np.asarray(self.rotation, dtype=np.float64)
            ok = r.shape == (3, 3) and np.all(np.isfinite(r))
            if not (ok and np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0):
                raise ValueError("rotation must be a 3x3 rotation matrix")
            self.rotation = r

    @classmethod
    def from_array(cls, array: np.ndarray, layout: str = "coco17", **kw) -> Detections:
        """From an array of shape [N, K, 3] holding (x, y, confidence)."""
        a = np.asarray(array, dtype=np.float64)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"expected shape [N, K, 3] of (x, y, confidence), got {a.shape}")
        return cls(a[..., :2], a[..., 2], layout, **kw)

    @classmethod
    def empty(cls, keypoint_count: int, layout: str = "coco17", index: int | None = None) -> Detections:
        return cls(np.zeros((0, keypoint_count, 2)), np.zeros((0, keypoint_count)), layout, index=index)

    def __len__(self) -> int:
        return self.keypoints.shape[0]


@dataclass
class PersonState:
    """One track's state after a frame.

    Attributes:
        id: track id, unique per Tracker and never reused.
        status: new / tracked / lost.
        size: the object's size [m] (height for a human) of the personalised skeleton.
        dof: pose parameters, shape [D]: root translation [m] (camera frame), then rotations [rad]; with
            ``output_filter`` on, the filtered pose (the fit itself is the tracker's state), which ``joints_cam``,
            ``joints_world`` and ``joint_quats`` follow.
        joints_cam: joint positions in the camera frame [m], shape [J, 3].
        joints_world: joint positions in the world frame [m] (Z up) when the camera has extrinsics, else None.
        keypoints_2d: reprojected keypoints of the layout [px] (distortion-free image), shape [K, 2]: the fit's
            (before the output filter), as ``residuals`` and ``confidence`` are.
        residuals: reprojection error per keypoint [px], NaN where the keypoint was not observed, shape [K].
        confidence: fraction of the detection's confidence explained by the fit, E_FIT / Σw, in [0, 1].
        age: frames since the track was created.
        time_since_update: frames since it was last matched to a detection (0 when matched this frame).
        detection: index of the matched candidate in this frame's Detections, -1 when none.
        root_base: rotation from the body frame to the camera frame, quaternion (x, y, z, w), shape [4].
    """

    id: int
    status: TrackStatus
    size: float
    dof: np.ndarray
    joints_cam: np.ndarray
    joints_world: np.ndarray | None
    keypoints_2d: np.ndarray
    residuals: np.ndarray
    confidence: float
    age: int
    time_since_update: int
    detection: int = -1
    root_base: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    stature: float | None = None
    """The personalised skeleton's height at rest [m]: ``size`` with the track's segment scales applied (a person
    whose legs were fitted 5% longer than the table's is that much taller); None where not computed."""
    joint_quats: np.ndarray | None = None
    """Joint orientations (body → camera) as unit quaternions (x, y, z, w), [J, 4], from the solve's own forward
    kinematics (float32 precision), so that live outputs need not recompute them; None where not available (refined
    offline states)."""

    @property
    def height(self) -> float:
        """A human's height [m]: the personalised skeleton's ``stature`` (``size`` where not computed)."""
        return self.stature if self.stature is not None else self.size
