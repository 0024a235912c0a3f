"""The tracker's host-side state of its person slots: one typed structure, grown as a whole.

Slot s is row s of every array here and of the kernels' Data; a free slot has ``id == -1``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from .appearance import SIZE as APPEARANCE_SIZE

IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])
MAX_SIZE_SAMPLES = 120
"""Size samples kept per track (the median over at most this many: a cost that does not grow with the track)."""


@dataclass
class Slots:
    """Per-slot track state, every array [capacity, ...].

    Attributes:
        id: track id, -1 for a free slot, int64.
        age: frames since the track was created, int64.
        time_since_update: frames since the track was last matched (0 when matched this frame), int64.
        size: the person's size (height) [m].
        fixed_size: the size was given (by the caller or the config) and is not re-estimated, bool.
        size_samples: per slot, the ground-plane size estimates [m] so far, NaN where none (their median is the
            size): the first ``size_frames`` in place, the later ones (upright frames) in a ring after them,
            [capacity, MAX_SIZE_SAMPLES].
        size_count: how many samples the slot's sizing has taken (beyond MAX_SIZE_SAMPLES the ring overwrites), int64.
        size_from: the age at which the current sizing began (0, or when the floor became known), int64.
        hist1, hist2: the pose [m, rad] at the last and the second-last update, [capacity, D].
        hist_n: how many poses the history holds (0, 1 or 2+), int64.
        base: body → camera rotation of the rest pose (x, y, z, w), [capacity, 4].
        bone: personalised bone offsets [m], [capacity, J, 3].
        kpoff: personalised keypoint offsets [m], [capacity, K, 3].
        kp_floor: each foot keypoint's height above the floor when standing [m] (0 for the others), [capacity, K].
        loss_root, loss_vel: the root position [m] and per-frame velocity [m] (camera frame) when the track was last
            matched, for re-identification, [capacity, 3].
        tentative: the track is not confirmed yet (not reported; its id is an internal key), bool.
        hits: frames in which the track was matched, int64.
        overlap: consecutive frames in which the track's fit coincided with an older track's (merging), int64.
        locked: consecutive frames in which the track's fit left confident keypoints far outside its robust fit
            term (a limb stuck in the wrong depth: see ``Tracker._recovery``), int64.
        app: the track's appearance descriptor (a slow running mean), [capacity, F]; app_n: frames averaged.
        out_pose, out_rate: the output filter's pose [m, rad] and its rate of change [per s] as last reported,
            [capacity, D] (see :mod:`wtrack.smoothing`).
        out_id, out_frame: the track id and the frame the output filter's state belongs to (it restarts where
            either differs: a new track in the slot, a gap), int64.
        seg_frames: frames of evidence in the track's estimate of its segment lengths (fits whose pose counted).
        seg_typical: the track's last fit had a pose typical enough to refine its segment lengths, bool.
        swap_run: consecutive frames in which the track's detection looked left/right swapped against its
            prediction (:mod:`wtrack.swaps`; undone in the first ``SWAP_RUN`` of them), int64.
        out_noise: the track's running keypoint noise (median reprojection error over the person's projected size),
            which sets how strongly the output filter smooths.
    """

    id: np.ndarray
    age: np.ndarray
    time_since_update: np.ndarray
    size: np.ndarray
    fixed_size: np.ndarray
    size_from: np.ndarray
    hist1: np.ndarray
    hist2: np.ndarray
    hist_n: np.ndarray
    base: np.ndarray
    bone: np.ndarray
    kpoff: np.ndarray
    kp_floor: np.ndarray
    loss_root: np.ndarray
    loss_vel: np.ndarray
    tentative: np.ndarray
    hits: np.ndarray
    overlap: np.ndarray
    locked: np.ndarray
    app: np.ndarray
    app_n: np.ndarray
    size_samples: np.ndarray
    size_count: np.ndarray
    out_pose: np.ndarray
    out_rate: np.ndarray
    out_id: np.ndarray
    out_frame: np.ndarray
    out_noise: np.ndarray
    seg_frames: np.ndarray
    seg_typical: np.ndarray
    swap_run: np.ndarray

    @classmethod
    def empty(cls, capacity: int, dof_count: int, joint_count: int, keypoint_count: int) -> Slots:
        """``capacity`` free slots."""
        n = capacity
        return cls(
            id=np.full(n, -1, dtype=np.int64),
            age=np.zeros(n, dtype=np.int64),
            time_since_update=np.zeros(n, dtype=np.int64),
            size=np.zeros(n),
            fixed_size=np.zeros(n, dtype=bool),
            size_from=np.zeros(n, dtype=np.int64),
            hist1=np.zeros((n, dof_count)),
            hist2=np.zeros((n, dof_count)),
            hist_n=np.zeros(n, dtype=np.int64),
            base=np.tile(IDENTITY_QUAT, (n, 1)),
            bone=np.zeros((n, joint_count, 3)),
            kpoff=np.zeros((n, keypoint_count, 3)),
            kp_floor=np.zeros((n, keypoint_count)),
            loss_root=np.zeros((n, 3)),
            loss_vel=np.zeros((n, 3)),
            tentative=np.zeros(n, dtype=bool),
            hits=np.zeros(n, dtype=np.int64),
            overlap=np.zeros(n, dtype=np.int64),
            locked=np.zeros(n, dtype=np.int64),
            app=np.zeros((n, APPEARANCE_SIZE)),
            app_n=np.zeros(n, dtype=np.int64),
            size_samples=np.full((n, MAX_SIZE_SAMPLES), np.nan),
            size_count=np.zeros(n, dtype=np.int64),
            out_pose=np.zeros((n, dof_count)),
            out_rate=np.zeros((n, dof_count)),
            out_id=np.full(n, -1, dtype=np.int64),
            out_frame=np.full(n, -2, dtype=np.int64),
            out_noise=np.zeros(n),
            seg_frames=np.zeros(n),
            seg_typical=np.ones(n, dtype=bool),
            swap_run=np.zeros(n, dtype=np.int64),
        )

    @property
    def capacity(self) -> int:
        return len(self.id)

    def live(self) -> np.ndarray:
        """Indices of the slots holding a track."""
        return np.nonzero(self.id >= 0)[0]

    def free(self) -> np.ndarray:
        """Indices of the free slots."""
        return np.nonzero(self.id < 0)[0]

    def grow(self, capacity: int) -> None:
        """Enlarge to ``capacity`` slots, keeping every slot's state; the new ones are free."""
        old = self.capacity
        if capacity <= old:
            return
        new = Slots.empty(capacity, self.hist1.shape[1], self.bone.shape[1], self.kpoff.shape[1])
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                getattr(new, f.name)[:old] = value
                setattr(self, f.name, getattr(new, f.name))
