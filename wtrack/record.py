"""A recording of tracked motion: what the tracker produced, per track id, ready for export."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .kernels import DofKind
from .skeleton import Skeleton
from .types import PersonState


@dataclass
class Track:
    """One track over time (only the frames where it was alive).

    Attributes:
        id: track id; size: object size [m].
        frames: input frame numbers, shape [F], int.
        dof: pose parameters per frame, shape [F, D].
        joints_cam: camera-frame joint positions [m], shape [F, J, 3].
        keypoints_2d: reprojected keypoints [px], shape [F, K, 2].
        status: per-frame status strings (new / tracked / lost).
        confidence: per-frame fit confidence in [0, 1], shape [F].
        root_base: body→camera rotation (x, y, z, w), shape [4].
    """

    id: int
    size: float
    root_base: np.ndarray
    frames: list[int] = field(default_factory=list)
    dof: list[np.ndarray] = field(default_factory=list)
    joints_cam: list[np.ndarray] = field(default_factory=list)
    keypoints_2d: list[np.ndarray] = field(default_factory=list)
    status: list[str] = field(default_factory=list)
    confidence: list[float] = field(default_factory=list)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(frames [F], dof [F, D], joints_cam [F, J, 3]) as arrays."""
        return np.asarray(self.frames), np.asarray(self.dof), np.asarray(self.joints_cam)

    @property
    def tracked(self) -> np.ndarray:
        """Per frame, whether the track was fitted to a detection (not extrapolated while lost), [F] bool."""
        return np.array([st != "lost" for st in self.status], dtype=bool)

    def trimmed(self) -> Track | None:
        """This track over its tracked span: the extrapolated frames before its first and after its last fitted
        frame dropped (lost frames in between stay, marked lost). None when it was never fitted."""
        hit = np.nonzero(self.tracked)[0]
        if len(hit) == 0:
            return None
        a, b = int(hit[0]), int(hit[-1]) + 1
        return Track(self.id, self.size, self.root_base, self.frames[a:b], self.dof[a:b], self.joints_cam[a:b],
                     self.keypoints_2d[a:b], self.status[a:b], self.confidence[a:b])  # fmt: skip


class Recording:
    """Collects ``Tracker.update()`` results frame by frame.

    Args:
        skeleton: the tracker's skeleton; camera: its camera; fps: frames per second of the input;
        layout: the keypoint layout.
    """

    def __init__(self, skeleton: Skeleton, camera: Camera, fps: float, layout: str) -> None:
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.skeleton, self.camera, self.fps, self.layout = skeleton, camera, float(fps), layout
        self.tracks: dict[int, Track] = {}
        self.frame_indices: list[int] = []

    @classmethod
    def for_tracker(cls, tracker, fps: float) -> Recording:
        return cls(tracker.skeleton, tracker.camera, fps, tracker.layout)

    def add(self, frame_index: int, states: list[PersonState]) -> None:
        """Record one frame's states (``frame_index`` is the input's frame number)."""
        self.frame_indices.append(int(frame_index))
        for s in states:
            t = self.tracks.get(s.id)
            if t is None:
                t = self.tracks[s.id] = Track(s.id, s.size, np.asarray(s.root_base, dtype=np.float64))
            t.size = s.size  # the final (refined) size personalises the exported skeleton
            t.frames.append(int(frame_index))
            t.dof.append(np.asarray(s.dof, dtype=np.float64))
            t.joints_cam.append(np.asarray(s.joints_cam, dtype=np.float64))
            t.keypoints_2d.append(np.asarray(s.keypoints_2d, dtype=np.float64))
            t.status.append(s.status.value)
            t.confidence.append(float(s.confidence))

    def for_export(self, min_track_frames: int = 0) -> Recording:
        """The recording as exports show it: every track over its tracked span (:meth:`Track.trimmed`), tracks with
        fewer than ``min_track_frames`` fitted frames left out (brief false detections, ghosts)."""
        out = Recording(self.skeleton, self.camera, self.fps, self.layout)
        out.frame_indices = list(self.frame_indices)
        for tid, t in self.tracks.items():
            kept = t.trimmed()
            if kept is not None and int(kept.tracked.sum()) >= min_track_frames:
                out.tracks[tid] = kept
        return out

    def select(self, ids: set[int] | None = None, frames: tuple[int | None, int | None] | None = None) -> Recording:
        """The recording restricted to track ``ids`` (all when None) and input frame numbers ``frames`` = (first,
        end): first ≤ frame < end, either side open when None. Tracks left without frames are dropped."""
        lo, hi = frames if frames is not None else (None, None)

        def keep(f: int) -> bool:
            return (lo is None or f >= lo) and (hi is None or f < hi)

        out = Recording(self.skeleton, self.camera, self.fps, self.layout)
        out.frame_indices = [f for f in self.frame_indices if keep(f)]
        for tid, t in self.tracks.items():
            if ids is not None and tid not in ids:
                continue
            idx = [i for i, f in enumerate(t.frames) if keep(f)]
            if not idx:
                continue
            out.tracks[tid] = Track(t.id, t.size, t.root_base, [t.frames[i] for i in idx], [t.dof[i] for i in idx],
                                    [t.joints_cam[i] for i in idx], [t.keypoints_2d[i] for i in idx],
                                    [t.status[i] for i in idx], [t.confidence[i] for i in idx])  # fmt: skip
        return out

    @property
    def frame_range(self) -> tuple[int, int]:
        """(first, last) input frame numbers, (0, 0) when empty."""
        return (min(self.frame_indices), max(self.frame_indices)) if self.frame_indices else (0, 0)

    def stage_transform(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) mapping camera-frame points to the export world (:func:`stage_transform`)."""
        return stage_transform(self.camera)

    def skeleton_pose(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame joint positions [F, J, 3] and rotations [F, J, 3, 3] of a track on one skeleton.

        Every export uses the track's final size: while a ground-plane height estimate settles over a track's
        first frames the online joints come from slightly different bone lengths; here all frames share one
        personalised skeleton (constant bone lengths, as BVH and UsdSkel rigs expect). The root is unchanged.
        """
        _, dof, _ = track.arrays()
        scale = self.skeleton.dof_kind == DofKind.SCALE
        dof = dof.copy()
        dof[:, scale] = dof[-1, scale]  # the final segment lengths too
        return self.skeleton.forward_kinematics(dof, track.size, track.root_base)

    def stature(self, track: Track) -> float:
        """The track's exported height [m]: its final size with its final segment scales (the rest skeleton's
        vertical extent, as the exports build it)."""
        return float(self.skeleton.stature(track.size, np.asarray(track.dof[-1])))

    def bone_offsets(self, track: Track) -> np.ndarray:
        """The track's final personalised rest bones [m], [J, 3] (size and segment scales)."""
        skel = self.skeleton
        off = skel.bone_offsets(track.size)
        final = np.asarray(track.dof[-1])
        has = skel.joint_scale_dof >= 0
        off[has] *= 1.0 + final[skel.joint_scale_dof[has]][:, None]
        return off

    def world_joint_transforms(self, track: Track) -> tuple[np.ndarray, np.ndarray]:
        """Export-world joint rotations [F, J, 3, 3] (body frames) and positions [F, J, 3] of a track."""
        A, b = self.stage_transform()
        pos, rot = self.skeleton_pose(track)
        return np.einsum("ab,fjbc->fjac", A, rot), pos @ A.T + b


def stage_transform(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """(A, b) mapping camera-frame points to the export world: x_w = A·x_c + b [m], world Z up.

    With extrinsics the world is the calibrated one. Without, the camera is taken as level at the origin,
    looking along +y: x_w = x_c, y_w = z_c, z_w = −y_c (the tracker's own up assumption).
    """
    if camera.has_extrinsics:
        return camera.R.T.copy(), -camera.R.T @ camera.t
    return np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), np.zeros(3)
