"""A recording of tracked motion: what the tracker produced, per track id, ready for export."""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .camera import Camera
from .kernels import DofKind
from .skeleton import Skeleton
from .spool import Spool, SpoolColumn, StatusColumn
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
    rows: array | None = None
    """Spooled tracks (:class:`Recording` with ``spool``): the spool rows of the frames (``dof``, ``joints_cam`` and
    ``keypoints_2d`` are then :class:`wtrack.spool.SpoolColumn` s over them); None for tracks held in memory."""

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

    def take(self, idx) -> Track:
        """This track at frame positions ``idx`` (ascending), keeping how each column is stored."""

        def pick(col):
            if hasattr(col, "take"):
                return col.take(idx)
            if isinstance(col, array):
                return array(col.typecode, (col[int(i)] for i in idx))
            return [col[int(i)] for i in idx]

        return Track(self.id, self.size, self.root_base, pick(self.frames), pick(self.dof), pick(self.joints_cam),
                     pick(self.keypoints_2d), pick(self.status), pick(self.confidence))  # fmt: skip


class Recording:
    """Collects ``Tracker.update()`` results frame by frame.

    Args:
        skeleton: the tracker's skeleton; camera: its camera; fps: frames per second of the input;
        layout: the keypoint layout.
    """

    def __init__(self, skeleton: Skeleton, camera: Camera, fps: float, layout: str, *,
                 spool: str | Path | bool | None = None) -> None:  # fmt: skip
        if not fps > 0:
            raise ValueError(f"fps must be > 0, got {fps}")
        self.skeleton, self.camera, self.fps, self.layout = skeleton, camera, float(fps), layout
        self.tracks: dict[int, Track] = {}
        self.frame_indices: list[int] = []
        self.rotations: dict[int, np.ndarray] = {}
        """Per input frame, a turning camera's orientation relative to ``camera`` (x_frame = R @ x_cam, [3, 3];
        :attr:`wtrack.Detections.rotation`); empty for a still camera."""
        self._spool: Spool | None = None
        self._owns_spool = True
        if spool:
            # Long runs: the per-frame arrays go to a temporary file (in folder ``spool``, or the system's when
            # True), so memory stays flat however long the recording; close() removes it.
            K = len(skeleton.layout_sites(layout))
            fields = {"dof": (skeleton.dof_count,), "joints_cam": (skeleton.joint_count, 3), "keypoints_2d": (K, 2)}
            self._spool = Spool(fields, None if spool is True else spool)
            self.frame_indices = array("q")

    @classmethod
    def for_tracker(cls, tracker, fps: float, spool: str | Path | bool | None = None) -> Recording:
        return cls(tracker.skeleton, tracker.camera, fps, tracker.layout, spool=spool)

    @property
    def spooled(self) -> bool:
        """Whether the per-frame arrays live in a spool file (see ``spool``)."""
        return self._spool is not None

    def close(self) -> None:
        """Remove the spool file, if any (the recording's arrays are gone after this)."""
        if self._spool is not None and self._owns_spool:
            self._spool.close()

    def __enter__(self) -> Recording:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add(self, frame_index: int, states: list[PersonState]) -> None:
        """Record one frame's states (``frame_index`` is the input's frame number)."""
        self.frame_indices.append(int(frame_index))
        for s in states:
            t = self.tracks.get(s.id)
            if t is None:
                t = self.tracks[s.id] = self._new_track(s)
            t.size = s.size  # the final (refined) size personalises the exported skeleton
            t.frames.append(int(frame_index))
            if t.rows is not None:
                t.rows.append(self._spool.append(dof=s.dof, joints_cam=s.joints_cam, keypoints_2d=s.keypoints_2d))
            else:
                t.dof.append(np.asarray(s.dof, dtype=np.float64))
                t.joints_cam.append(np.asarray(s.joints_cam, dtype=np.float64))
                t.keypoints_2d.append(np.asarray(s.keypoints_2d, dtype=np.float64))
            t.status.append(s.status.value)
            t.confidence.append(float(s.confidence))

    def _new_track(self, s: PersonState) -> Track:
        base = np.asarray(s.root_base, dtype=np.float64)
        if self._spool is None:
            return Track(s.id, s.size, base)
        rows = array("q")
        sp = self._spool
        return Track(s.id, s.size, base, array("q"), SpoolColumn(sp, rows, "dof"), SpoolColumn(sp, rows, "joints_cam"),
                     SpoolColumn(sp, rows, "keypoints_2d"), StatusColumn(), array("d"), rows)  # fmt: skip

    def for_export(self, min_track_frames: int = 0) -> Recording:
        """The recording as exports show it: every track over its tracked span (:meth:`Track.trimmed`), tracks with
        fewer than ``min_track_frames`` fitted frames left out (brief false detections, ghosts)."""
        out = self._derived()
        out.frame_indices = self.frame_indices[:]
        for tid, t in self.tracks.items():
            kept = t.trimmed()
            if kept is not None and int(kept.tracked.sum()) >= min_track_frames:
                out.tracks[tid] = kept
        return out

    def select(self, ids: set[int] | None = None, frames: tuple[int | None, int | None] | None = None) -> Recording:
        """The recording restricted to track ``ids`` (all when None) and input frame numbers ``frames`` = (first,
        end): first ≤ frame < end, either side open when None. Tracks left without frames are dropped."""
        lo, hi = frames if frames is not None else (None, None)

        def keep(f: np.ndarray) -> np.ndarray:
            m = np.ones(len(f), bool) if lo is None else f >= lo
            return m if hi is None else m & (f < hi)

        out = self._derived()
        fi = np.asarray(self.frame_indices, dtype=np.int64)
        kept = fi[keep(fi)]
        out.frame_indices = kept.tolist() if not self.spooled else array("q", kept.tobytes())
        for tid, t in self.tracks.items():
            if ids is not None and tid not in ids:
                continue
            idx = np.nonzero(keep(np.asarray(t.frames, dtype=np.int64)))[0]
            if len(idx) == 0:
                continue
            out.tracks[tid] = t if len(idx) == len(t.frames) else t.take(idx)
        return out

    def _derived(self) -> Recording:
        """An empty recording of the same skeleton, camera, fps and layout, sharing this one's spool (if any)."""
        out = Recording(self.skeleton, self.camera, self.fps, self.layout)
        out.rotations = self.rotations
        out._spool, out._owns_spool = self._spool, False  # the spool stays this recording's to close
        if self.spooled:
            out.frame_indices = array("q")
        return out

    @property
    def frame_range(self) -> tuple[int, int]:
        """(first, last) input frame numbers, (0, 0) when empty."""
        return (min(self.frame_indices), max(self.frame_indices)) if len(self.frame_indices) else (0, 0)

    def stage_transform(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, b) mapping camera-frame points to the export world (:func:`stage_transform`)."""
        return stage_transform(self.camera)

    def skeleton_pose(self, track: Track, part: slice | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Camera-frame joint positions [F, J, 3] and rotations [F, J, 3, 3] of a track on one skeleton (of its
        frames ``part`` only when given: exports of long recordings go chunk by chunk).

        Every export uses the track's final size: while a ground-plane height estimate settles over a track's
        first frames the online joints come from slightly different bone lengths; here all frames share one
        personalised skeleton (constant bone lengths, as BVH and UsdSkel rigs expect). The root is unchanged.
        """
        dof = np.asarray(track.dof if part is None else track.dof[part])
        final = np.asarray(track.dof[-1])
        scale = self.skeleton.dof_kind == DofKind.SCALE
        dof = dof.copy()
        dof[:, scale] = final[scale]  # the final segment lengths too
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
