"""The multi-person tracker: counting, association, spawn/delete, and one batched solve per frame (paper §4).

Per frame, in three host phases around two launches (the public phase protocol that :mod:`wtrack.batch` drives
for many trackers at once):

1. :meth:`Tracker.begin` — sanitise the candidates (non-finite or off-image keypoints become missing; tiny
   candidates are dropped), remove the lens distortion, predict every live track (the frame's one prediction) and
   upload it; then the *predict* launch projects the prediction (:meth:`wtrack.launch.Launcher.predict`);
2. :meth:`Tracker.plan` — associate tracks and candidates by Eq. 4 (:mod:`wtrack.association`), spawn a track for
   each unmatched candidate with score ≥ α and a visible torso (sizing §4.1 in :mod:`wtrack.sizing`, placement
   §4.2 in :mod:`wtrack.placement`), and upload the solve's inputs; then the *solve* launch fits Eq. 1 for all
   matched and new tracks (:func:`wtrack.kernels.solve`), warm-started at the prediction;
3. :meth:`Tracker.finish` — read the solution back, age unmatched tracks, delete those past ``max_age``, refine
   sizes, and return the states.

Slot arrays have a fixed capacity on the Warp device; spawning and deleting flip a slot's use, and a full tracker
doubles its capacity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import warp as wp

from .association import associate, association_cost
from .calibration import SelfCalibration
from .camera import Camera
from .config import TrackerConfig
from .kernels import Data, DofKind, SolveParams, make_data
from .launch import Launcher, Transfer
from .model import contact_keypoints, model_for_config, person_offsets
from .placement import facing_bases, root_from_torso
from .roles import LayoutRoles, group_mean
from .sizing import size_from_ground
from .skeleton import Skeleton, load_skeleton
from .slots import Slots
from .types import Detections, PersonState, TrackStatus


@dataclass
class Candidates:
    """A frame's usable detections, sanitised and undistorted (M candidates).

    Attributes:
        px: keypoints [px], [M, K, 2]. conf: confidences in [0, 1] (0 = missing), [M, K].
        vis_w: confidences of the visible keypoints (≥ ``keypoint_threshold``), 0 elsewhere, [M, K].
        score: detection scores, [M]. extent: pixel extent of the visible keypoints [px], [M].
        source: index of each candidate in the frame's Detections, [M]. sizes: caller-given sizes [m] or None.
    """

    px: np.ndarray
    conf: np.ndarray
    vis_w: np.ndarray
    score: np.ndarray
    extent: np.ndarray
    source: np.ndarray
    sizes: np.ndarray | None

    def __len__(self) -> int:
        return len(self.px)


@dataclass
class Frame:
    """What one frame's phases hand each other (see the module docstring); S is the slot capacity.

    Attributes:
        candidates: the frame's candidates.
        live: slots holding a track when the frame began.
        pred: the prediction of every slot's pose [m, rad], [S, D] (the frame's one prediction).
        pred_px: the projected prediction [px], [S, K, 2], None when no track was live.
        matches: (slot, candidate) pairs of matched tracks, [n, 2].
        solve: slots solved this frame (matched and new), [S] bool.
        det_of_slot: each solved slot's candidate, -1 elsewhere, [S].
        is_new: slots spawned this frame, [S] bool.
        revived: dormant slots re-identified this frame (restarted like new ones, keeping their id), [S] bool.
        hypotheses: (new track's slot, spare slot solving it from another start), [n, 2].
        obs, w: the keypoints [px] and confidences each slot is fitted to, [S, K, 2] and [S, K].
        sigma: the fit term's σ of each slot [px], [S].
    """

    candidates: Candidates
    live: np.ndarray
    pred: np.ndarray
    pred_px: np.ndarray | None = None
    matches: np.ndarray | None = None
    solve: np.ndarray | None = None
    det_of_slot: np.ndarray | None = None
    is_new: np.ndarray | None = None
    revived: np.ndarray | None = None
    hypotheses: np.ndarray | None = None
    obs: np.ndarray | None = None
    w: np.ndarray | None = None
    sigma: np.ndarray | None = None

    @property
    def needs_prediction(self) -> bool:
        """Whether the predict launch must run before :meth:`Tracker.plan`."""
        return len(self.live) > 0

    @property
    def needs_solve(self) -> bool:
        """Whether the solve launch must run before :meth:`Tracker.finish` (after :meth:`Tracker.plan`)."""
        return self.solve is not None and bool(self.solve.any())


HYPOTHESIS_MARGIN = 0.05
"""A start hypothesis replaces a new track's fit when its E is larger by this fraction of Σw (the largest E)."""


def hypothesis_poses(skeleton: Skeleton) -> list[np.ndarray]:
    """Other starting poses for new tracks (root DOFs zero): a deep bend of hips and knees with the trunk forward,
    for skeletons that have those joints (the human); none otherwise."""
    names = {n: i for i, n in enumerate(skeleton.dof_names)}
    need = ("l_hip.rx", "r_hip.rx", "l_knee.r", "r_knee.r", "spine.rx")
    if not all(n in names for n in need):
        return []
    bent = np.zeros(skeleton.dof_count)
    for side in ("l", "r"):
        bent[names[f"{side}_hip.rx"]] = -1.5
        bent[names[f"{side}_knee.r"]] = 1.6
    bent[names["spine.rx"]] = 0.3
    return [np.clip(bent, skeleton.dof_lower, skeleton.dof_upper)]


class Tracker:
    """Tracks every articulated object (person) seen by one camera.

    Args:
        camera: the camera; its extrinsics, when given, enable ground-plane sizing and world-frame output.
        config: tracker settings (defaults, or ``TrackerConfig.paper()``).
        skeleton: a Skeleton, a skeleton file path or a shipped name; the default human skeleton when None.
        layout: the keypoint layout of the detections (``coco17``, ``body25``, ``halpe26``, ``coco18``, ...).
        device: Warp device (``"cpu"``, ``"cuda"``, ``"cuda:0"``); Warp's default when None.
        shared_data: slots that are a view into a batch's arrays (see :class:`wtrack.batch.BatchTracker`): the
            tracker then runs no launches of its own (the batch does) and its capacity is fixed.
    """

    def __init__(
        self,
        camera: Camera,
        config: TrackerConfig | None = None,
        *,
        skeleton: Skeleton | str | None = None,
        layout: str = "coco17",
        device: str | None = None,
        shared_data: Data | None = None,
    ) -> None:
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a wtrack.Camera, got {type(camera).__name__}")
        self.camera = camera
        self.skeleton = skeleton if isinstance(skeleton, Skeleton) else load_skeleton(skeleton)
        self.config = (config or TrackerConfig()).resolved(self.skeleton)
        self._known_heights = self.config.height_of  # track id -> stature [m] the user gave
        self.layout = layout
        self.K = len(self.skeleton.layout_sites(layout))
        self.device = wp.get_device(device)
        self.roles = LayoutRoles.build(self.skeleton, layout)
        c = self.config
        self.model = model_for_config(self.skeleton, layout, c, self.device)
        self.params = SolveParams(
            method=c.solver.value,
            iterations=c.iterations,
            w_limit=c.w_limit,
            w_pose=1.0,  # the pose-prior weights are folded into the model's dof_prior
            lm_lambda=c.lm_lambda,
            step=c.gradient_step,
            w_floor=c.w_floor,
            w_contact=c.w_contact,
        )
        self._contact = contact_keypoints(self.skeleton, layout)
        self._hyp_poses = hypothesis_poses(self.skeleton)
        self._scale_dofs = self.skeleton.dof_kind == DofKind.SCALE
        self.transfer = Transfer()
        self._shared = shared_data is not None
        self._ids_issued = 0
        self.launcher: Launcher | None = None
        capacity = shared_data.person_capacity if shared_data is not None else c.capacity
        self.slots = Slots.empty(capacity, self.skeleton.dof_count, self.skeleton.joint_count, self.K)
        self._attach(shared_data if shared_data is not None else make_data(self.model, capacity, self.device))
        self.calibration: SelfCalibration | None = None
        if c.self_calibrate and not camera.has_extrinsics and len(self.roles.upright) >= 2:
            self.calibration = SelfCalibration(camera, self.roles, self.skeleton.size_default,
                                               estimate_focal=c.estimate_focal)  # fmt: skip
        self._calibrated_at = 0
        self.observation_log = None
        """An :class:`wtrack.offline.ObservationLog` to keep what each frame fitted (for offline refinement)."""
        self.floor = None
        """The latest self-calibration (:class:`wtrack.calibration.FloorEstimate`), None until one is made."""
        self.reset()

    def _attach(self, data: Data) -> None:
        """Use ``data`` for the slots (a new allocation, or a batch's view); graphs and staging start afresh."""
        self.data = data
        self.transfer.clear()
        self._geometry_dirty = True
        self.data.inputs.camera.assign(np.tile(self.camera.intrinsics.astype(np.float32), (self.capacity, 1)))
        if not self._shared:
            self.launcher = Launcher(self.model, data, self.params)

    def _grow(self, needed: int) -> None:
        """Double the capacity until ``needed`` slots fit, keeping every live track's state."""
        new_cap = self.capacity
        while new_cap < needed:
            new_cap *= 2
        old, cap = self.data.arrays(), self.capacity
        data = make_data(self.model, new_cap, self.device)
        for name, arr in data.arrays().items():
            full = arr.numpy()
            full[:cap] = old[name].numpy()
            arr.assign(full)
        self.slots.grow(new_cap)
        self._attach(data)

    @property
    def capacity(self) -> int:
        """Person slots allocated now (doubles when full)."""
        return self.slots.capacity

    def reset(self) -> None:
        """Forget every track (ids keep counting up: an id is never reused by this tracker)."""
        self.slots.id[:] = -1
        self.slots.hist_n[:] = 0
        self.frame = 0

    @property
    def track_count(self) -> int:
        """Tracks reported now (new, tracked and lost; dormant ones waiting for re-identification not counted)."""
        return len(self._reported())

    def _reported(self) -> np.ndarray:
        """Live slots that are reported: matched, or unmatched for at most ``max_age`` frames."""
        live = self.slots.live()
        return live[self.slots.time_since_update[live] <= self.config.max_age]

    @property
    def ids_issued(self) -> int:
        """How many track ids this tracker has handed out (ids are 0, 1, ... and never reused)."""
        return self._ids_issued

    # ---- the frame -------------------------------------------------------------------------------------------
    def update(self, detections: Detections) -> list[PersonState]:
        """Track one frame. Returns the state of every live track (new, tracked and lost)."""
        frame = self.begin(detections)
        if frame.needs_prediction:
            self.launcher.predict()
        if self.plan(frame):
            self.launcher.solve()
        return self.finish(frame)

    def begin(self, detections: Detections) -> Frame:
        """Phase 1: sanitise the candidates, predict every slot and upload the prediction of the live ones.

        Run the predict launch next when ``frame.needs_prediction``.
        """
        cand = self._candidates(detections)
        live = self.slots.live()
        pred = self._predict()
        if len(live):
            active = np.zeros(self.capacity, dtype=np.int32)
            active[live] = 1
            self._upload_geometry()
            self.transfer.put(self.data.inputs.dof_pred, pred.astype(np.float32))
            self.transfer.put(self.data.inputs.active, active)
        return Frame(candidates=cand, live=live, pred=pred)

    def plan(self, frame: Frame) -> bool:
        """Phase 2: associate, spawn, and upload the solve's inputs. Returns whether the solve launch must run."""
        cfg, cand = self.config, frame.candidates
        matches = np.zeros((0, 2), dtype=np.int64)
        unmatched = list(range(len(cand)))
        dormant = frame.live[self.slots.time_since_update[frame.live] > cfg.max_age]
        live = frame.live[self.slots.time_since_update[frame.live] <= cfg.max_age]
        if len(live):
            (frame.pred_px,) = self.transfer.get(self.data.kp_px)
            root_z = np.maximum(frame.pred[live, 2], 0.1)
            track_px = self.camera.focal * self.slots.size[live] / root_z
            cost = association_cost(frame.pred_px[live], track_px, cand.px, cand.conf)
            pairs, unmatched, _ = associate(cost, cfg.gate)
            pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
            # A matched candidate with a very low score counts as a miss (paper §4.3).
            ok = cand.score[pairs[:, 1]] >= cfg.min_track_score
            matches = np.stack([live[pairs[ok, 0]], pairs[ok, 1]], axis=1)
            unmatched = sorted(set(unmatched) | set(pairs[~ok, 1].tolist()))
        revived = np.array(self._revive(cand, unmatched, dormant), dtype=np.int64).reshape(-1, 2)
        unmatched = [m for m in unmatched if m not in set(revived[:, 1].tolist())]
        new = np.array(self._spawn(cand, unmatched), dtype=np.int64).reshape(-1, 2)
        hyp = self._hypotheses(new)
        new = np.concatenate([new, hyp[:, [1, 2]]]) if len(hyp) else new
        frame.hypotheses = hyp[:, :2]
        S = self.capacity
        if len(frame.pred) < S:  # the spawn grew the slots: the new ones are free or new (started below)
            frame.pred = np.concatenate([frame.pred, np.zeros((S - len(frame.pred), frame.pred.shape[1]))])
        pairs = np.concatenate([matches, revived, new])
        solved, m_idx = pairs[:, 0], pairs[:, 1]
        frame.matches = matches
        frame.solve = np.zeros(S, dtype=bool)
        frame.solve[solved] = True
        frame.det_of_slot = np.full(S, -1, dtype=np.int64)
        frame.det_of_slot[solved] = m_idx
        frame.is_new = np.zeros(S, dtype=bool)
        frame.is_new[new[:, 0]] = True
        frame.revived = np.zeros(S, dtype=bool)
        frame.revived[revived[:, 0]] = True
        fresh = frame.is_new | frame.revived  # start from the placed rest pose, σ annealed
        frame.obs = np.zeros((S, self.K, 2))
        frame.w = np.zeros((S, self.K))
        sigma = np.full(S, 10.0)
        frame.obs[solved] = cand.px[m_idx]
        frame.w[solved] = cand.conf[m_idx]
        sigma[solved] = np.maximum(cfg.sigma_fraction * cand.extent[m_idx], 1.0)
        frame.sigma = sigma
        sigma_start = np.where(fresh, sigma * cfg.sigma_anneal_new, sigma)
        smooth = np.where(self.slots.hist_n >= 1, cfg.w_smooth, 0.0)
        start = np.where(fresh[:, None], self.slots.hist1, frame.pred)  # new tracks: their initial pose
        inp, put = self.data.inputs, self.transfer.put
        for arr, host in ((inp.obs_px, frame.obs), (inp.obs_w, frame.w), (inp.sigma, sigma),
                          (inp.sigma_start, sigma_start), (inp.smooth_w, smooth), (self.data.dof, start),
                          (inp.dof_pred, start)):  # fmt: skip
            put(arr, host.astype(np.float32))
        self._upload_geometry()
        put(inp.active, frame.solve.astype(np.int32))
        return frame.needs_solve

    def finish(self, frame: Frame) -> list[PersonState]:
        """Phase 3: read the solution back, age and delete tracks, refine sizes, and build the states."""
        cfg, sl = self.config, self.slots
        solve = frame.solve
        d = self.data
        dof, joints, kp, energy = (a.astype(np.float64) for a in self.transfer.get(d.dof, d.kin.joint_pos, d.kp_px,
                                                                                   d.energy))  # fmt: skip
        if frame.hypotheses is not None and len(frame.hypotheses):
            # A new track keeps whichever start explained its keypoints best; the hypothesis slots are free again.
            wsum = frame.w.sum(1)
            for s_, h in frame.hypotheses:
                # Only a clearly better fit wins: where both explain the keypoints alike the depth is truly
                # ambiguous, and the standing start is the likelier (measured on wtrack eval).
                if energy[h] > energy[s_] + HYPOTHESIS_MARGIN * wsum[s_]:
                    dof[s_], joints[s_], kp[s_], energy[s_] = dof[h], joints[h], kp[h], energy[h]
            h = frame.hypotheses[:, 1]
            solve = solve.copy()
            solve[h] = False
            frame.solve, frame.det_of_slot[h], frame.is_new[h] = solve, -1, False
        lost = (sl.id >= 0) & ~solve
        # Where a track was and how it moved when it lost its detections: re-identification extrapolates from it.
        newly_lost = lost & (sl.time_since_update == 0)
        sl.loss_root[newly_lost] = sl.hist1[newly_lost, 0:3]
        sl.loss_vel[newly_lost] = np.where((sl.hist_n[newly_lost] >= 2)[:, None],
                                           sl.hist1[newly_lost, 0:3] - sl.hist2[newly_lost, 0:3], 0.0)  # fmt: skip
        sl.hist2 = np.where(solve[:, None] | lost[:, None], sl.hist1, sl.hist2)
        sl.hist1 = np.where(solve[:, None], dof, np.where(lost[:, None], frame.pred, sl.hist1))
        sl.hist_n = np.where(solve, sl.hist_n + 1, sl.hist_n)
        sl.time_since_update = np.where(solve, 0, np.where(lost, sl.time_since_update + 1, sl.time_since_update))
        sl.age = np.where(sl.id >= 0, sl.age + 1, sl.age)
        sl.id[lost & (sl.time_since_update > cfg.max_age + cfg.reid_frames)] = -1
        self._refine_sizes(frame.candidates, frame.matches)
        self._keep_known_heights(np.nonzero(solve)[0])
        self._self_calibrate(frame)
        if self.observation_log is not None:
            for s in np.nonzero(solve)[0]:
                self.observation_log.add(self.frame, sl.id[s], frame.obs[s], frame.w[s], frame.sigma[s],
                                         (float(sl.size[s]), sl.bone[s].copy(), sl.kpoff[s].copy(), sl.base[s].copy(),
                                          sl.kp_floor[s].copy()))  # fmt: skip

        residual = np.linalg.norm(kp - frame.obs, axis=2)
        residual[frame.w <= 0] = np.nan
        wsum = frame.w.sum(1)
        confidence = np.where(wsum > 0, np.clip(energy / np.maximum(wsum, 1e-12), 0.0, 1.0), 0.0)
        src = frame.candidates.source
        out = []
        for s in self._reported():
            if solve[s]:
                jc, kps, res, conf_s = joints[s], kp[s], residual[s], float(confidence[s])
                status = TrackStatus.NEW if frame.is_new[s] else TrackStatus.TRACKED
                det_index = int(src[frame.det_of_slot[s]])
            else:
                # A lost track shows its prediction (FK of the predict launch, left untouched by the solve).
                jc = joints[s] if frame.pred_px is not None else np.zeros((self.skeleton.joint_count, 3))
                kps = frame.pred_px[s] if frame.pred_px is not None else np.zeros((self.K, 2))
                res, conf_s, status, det_index = np.full(self.K, np.nan), 0.0, TrackStatus.LOST, -1
            out.append(
                PersonState(
                    id=int(sl.id[s]),
                    status=status,
                    size=float(sl.size[s]),
                    dof=sl.hist1[s].copy(),
                    joints_cam=jc.copy(),
                    joints_world=self.camera.cam_to_world(jc) if self.camera.has_extrinsics else None,
                    keypoints_2d=kps.copy(),
                    residuals=res,
                    confidence=conf_s,
                    age=int(sl.age[s]),
                    time_since_update=int(sl.time_since_update[s]),
                    detection=det_index,
                    root_base=sl.base[s].copy(),
                    stature=float(self.skeleton.stature(sl.size[s], sl.hist1[s])),
                )
            )
        out.sort(key=lambda p: p.id)
        self.frame += 1
        return out

    # ---- per-frame input and prediction ----------------------------------------------------------------------
    def _candidates(self, det: Detections) -> Candidates:
        """Sanitised, undistorted candidates of ``det``."""
        if not isinstance(det, Detections):
            raise TypeError(f"update() takes wtrack.Detections, got {type(det).__name__}")
        if det.layout != self.layout:
            raise ValueError(f"detections are in layout '{det.layout}' but this tracker expects '{self.layout}'")
        if det.keypoints.shape[1] != self.K and len(det):
            raise ValueError(f"layout '{self.layout}' has {self.K} keypoints, detections have {det.keypoints.shape[1]}")
        px = det.keypoints.reshape(-1, self.K, 2).copy()
        conf = det.confidence.reshape(-1, self.K).copy()
        bad = ~np.all(np.isfinite(px), axis=-1) | ~np.isfinite(conf)
        conf = np.clip(np.where(bad, 0.0, conf), 0.0, 1.0)
        px = np.where(bad[..., None], 0.0, px)
        conf = np.where(self.camera.in_image(px), conf, 0.0)
        px = self.camera.undistort(px)
        vis = conf >= self.config.keypoint_threshold
        lo = np.where(vis[..., None], px, np.inf).min(1)
        hi = np.where(vis[..., None], px, -np.inf).max(1)
        extent = np.where(vis.sum(1) >= 2, np.max(hi - lo, axis=1), 0.0)
        if det.score is not None:
            score = np.clip(np.nan_to_num(det.score, nan=0.0), 0.0, 1.0)
        else:
            score = conf.mean(1) if self.K else np.zeros(len(conf))
        keep = extent >= self.config.min_person_px
        src = np.nonzero(keep)[0]
        sizes = det.size[src] if det.size is not None else None
        vis_w = np.where(vis, conf, 0.0)
        return Candidates(px[keep], conf[keep], vis_w[keep], score[keep], extent[keep], src, sizes)

    def _predict(self) -> np.ndarray:
        """Constant-velocity prediction of every slot's pose, [capacity, D]; a lost track's velocity decays."""
        sl = self.slots
        vel = np.where((sl.hist_n >= 2)[:, None], sl.hist1 - sl.hist2, 0.0)
        vel[:, self._scale_dofs] = 0.0  # segment lengths are constants: predict no change
        decay = np.where(sl.time_since_update > 0, self.config.lost_velocity_decay, self.config.velocity_damping)
        return sl.hist1 + vel * decay[:, None]

    def _upload_geometry(self) -> None:
        """Per-person skeletons change only at a spawn or a size refinement, the floor only with the camera: upload
        them only then."""
        if self._geometry_dirty:
            inp, sl = self.data.inputs, self.slots
            self.transfer.put(inp.bone_offset, sl.bone.astype(np.float32))
            self.transfer.put(inp.kp_offset, sl.kpoff.astype(np.float32))
            self.transfer.put(inp.root_base, sl.base.astype(np.float32))
            self.transfer.put(inp.kp_floor, sl.kp_floor.astype(np.float32))
            self.transfer.put(inp.floor, np.tile(self._floor_plane(), (self.capacity, 1)).astype(np.float32))
            self._geometry_dirty = False

    def _floor_plane(self) -> np.ndarray:
        """(n, c) of the floor in the camera frame (n·x + c is the height above it [m]); zeros without extrinsics."""
        if not self.camera.has_extrinsics:
            return np.zeros(4)
        n = self.camera.R[:, 2]
        return np.append(n, -n @ self.camera.t)

    # ---- spawning and sizing ---------------------------------------------------------------------------------
    def _hypotheses(self, new: np.ndarray) -> np.ndarray:
        """Spare slots that solve a new track's keypoints from other starting poses in the same launch: rows (track
        slot, hypothesis slot, candidate), [n, 3].

        A monocular fit from the standing rest pose finds a crouching or sitting person seen from the front with
        the thighs pointing away instead of toward the camera (the mirror ambiguity in depth), and stays there:
        from a deeply bent start it finds them. ``finish`` keeps whichever explains the keypoints best (energy).
        """
        cfg, sl = self.config, self.slots
        if not cfg.pose_hypotheses or not len(new) or not len(self._hyp_poses):
            return np.zeros((0, 3), dtype=np.int64)
        free = sl.free()
        used = set(new[:, 0].tolist())
        free = np.array([f for f in free if f not in used], dtype=np.int64)
        need = len(new) * len(self._hyp_poses)
        if len(free) < need and not self._shared:
            self._grow(self.capacity + need - len(free))
            free = np.array([f for f in sl.free() if f not in used], dtype=np.int64)
        rows = []
        for (s, c), h in zip(((s, c) for s, c in new for _ in self._hyp_poses), free, strict=False):
            pose = self._hyp_poses[len(rows) % len(self._hyp_poses)]
            for name in ("size", "base", "bone", "kpoff", "kp_floor"):
                getattr(sl, name)[h] = getattr(sl, name)[s]
            sl.hist1[h] = np.where(np.arange(len(pose)) < 3, sl.hist1[s], pose)
            rows.append((s, h, c))
        self._geometry_dirty = True
        return np.array(rows, dtype=np.int64).reshape(-1, 3)

    def _spawn(self, cand: Candidates, unmatched: list[int]) -> list[tuple[int, int]]:
        """Create tracks for unmatched candidates with score ≥ α and a visible torso. Returns (slot, candidate)."""
        cfg = self.config
        if not unmatched:
            return []
        idx = self._spawnable(cand, unmatched)
        if len(idx) == 0:
            return []
        cpx, cw = cand.px[idx], cand.vis_w[idx]
        skel = self.skeleton
        prior = float(cfg.size) if cfg.size is not None else skel.size_default
        size = np.full(len(idx), prior)
        fixed = np.zeros(len(idx), dtype=bool)
        if cfg.adapt_size:
            if cand.sizes is not None:
                given = cand.sizes[idx]
                use = np.isfinite(given) & (given > 0)
                size = np.where(use, given, size)
                fixed |= use
            if cfg.size is not None:
                fixed[:] = True
            ground = size_from_ground(self.camera, cpx, cw, self.roles, prior, (skel.size_min, skel.size_max))
            use = ~fixed & np.isfinite(ground)
            size = np.where(use, ground, size)
        else:
            size[:] = skel.size_default
            fixed[:] = True
        if cfg.localize_root:
            root = root_from_torso(self.camera, cpx, cw, self.roles, size, cfg.depth_fraction)
            base = facing_bases(self.camera, root, cpx, cw, self.roles, size)
        else:
            # The paper's ablation: the zero pose, i.e. the root at the camera centre, facing it.
            root = np.zeros((len(idx), 3))
            base = facing_bases(self.camera, np.array([[0.0, 0.0, 1.0]] * len(idx)), cpx, 0 * cw, self.roles, size)

        free = self.slots.free()
        if len(free) < len(idx) and self._shared:
            # A batch's slots cannot grow: dormant tracks, longest unseen first, give theirs up.
            sl = self.slots
            dormant = sl.live()[sl.time_since_update[sl.live()] > cfg.max_age]
            evict = dormant[np.argsort(-sl.time_since_update[dormant])][: len(idx) - len(free)]
            sl.id[evict] = -1
            free = self.slots.free()
        if len(free) < len(idx):
            if self._shared:
                raise RuntimeError(
                    f"batch capacity of {self.capacity} person slots per sequence is too small "
                    f"({len(idx) - len(free)} more needed); pass a larger capacity"
                )
            self._grow(self.capacity + len(idx) - len(free))
            free = self.slots.free()
        sl, out = self.slots, []
        known = self._known_heights
        for i, m in enumerate(idx):
            s = int(free[i])
            sl.id[s] = self._ids_issued
            self._ids_issued += 1
            sl.age[s] = sl.time_since_update[s] = sl.hist_n[s] = sl.size_from[s] = 0
            if int(sl.id[s]) in known:  # a stature the user gave for this id: kept (see _keep_known_heights)
                size[i], fixed[i] = known[int(sl.id[s])], True
            sl.fixed_size[s] = fixed[i]
            sl.size_samples[s] = [] if fixed[i] or not np.isfinite(size[i]) else [float(size[i])]
            self._set_size(s, float(size[i]))
            init = np.zeros(skel.dof_count)
            init[0:3] = root[i]
            sl.hist1[s] = sl.hist2[s] = init
            sl.base[s] = base[i]
            out.append((s, int(m)))
        return out

    def _spawnable(self, cand: Candidates, unmatched: list[int]) -> np.ndarray:
        """The unmatched candidates that may start (or revive) a track: score ≥ α and a visible torso."""
        idx = np.array(unmatched, dtype=np.int64)
        if len(idx) == 0:
            return idx
        vis_w = cand.vis_w[idx]
        visible = [group_mean(cand.px[idx], vis_w, g)[1] for g in (self.roles.upper, self.roles.lower, self.roles.root)]
        return idx[(cand.score[idx] >= self.config.alpha) & visible[0] & visible[1] & visible[2]]

    def _revive(self, cand: Candidates, unmatched: list[int], dormant: np.ndarray):
        """Re-identification: match dormant tracks to candidates that would otherwise start new tracks, by where the
        person stands (the candidate placed by Eq. 2-3 at the track's size, against where the track would be had
        it walked on, or stopped, since it was last seen) and, with a floor, by stature. A match restarts the
        track from the placed rest pose, keeping its id and skeleton. Returns (slot, candidate) pairs."""
        cfg, sl = self.config, self.slots
        idx = self._spawnable(cand, unmatched) if len(dormant) and cfg.reid_frames > 0 else np.zeros(0, np.int64)
        if len(idx) == 0:
            return []
        cam, roles = self.camera, self.roles
        px, w = cand.px[idx], cand.vis_w[idx]
        unit = root_from_torso(cam, px, w, roles, np.ones(len(idx)), cfg.depth_fraction)  # linear in the size
        size = sl.size[dormant]
        roots = unit[None] * size[:, None, None]  # [T, M, 3]
        # Where the person would be had they walked on as when last seen, or had they stopped there.
        unseen = sl.time_since_update[dormant].astype(float)
        walked = sl.loss_root[dormant] + sl.loss_vel[dormant] * unseen[:, None]
        distance = np.full(roots.shape[:2], np.inf)
        for expected in (walked, sl.loss_root[dormant]):
            if cam.has_extrinsics:  # on the floor
                d = cam.cam_to_world(roots)[..., :2] - cam.cam_to_world(expected)[:, None, :2]
            else:  # in the camera's horizontal plane (x, z)
                d = (roots - expected[:, None])[..., [0, 2]]
            distance = np.minimum(distance, np.linalg.norm(d, axis=-1))
        gate = np.minimum(cfg.reid_distance + 0.02 * unseen, 3.0)
        cost = distance / gate[:, None]
        if cam.has_extrinsics:
            skel = self.skeleton
            stature = size_from_ground(cam, px, w, roles, skel.size_default, (skel.size_min, skel.size_max))
            differs = np.abs(stature[None] / size[:, None] - 1) > cfg.reid_size_ratio
            cost = np.where(differs & np.isfinite(stature)[None], np.inf, cost)
        pairs, _, _ = associate(cost, 1.0)
        out = []
        for t, m in pairs:
            s, c = int(dormant[t]), int(idx[m])
            root = roots[t, m]
            init = np.zeros(self.skeleton.dof_count)
            init[0:3] = root
            init[self._scale_dofs] = sl.hist1[s, self._scale_dofs]  # the person's segment lengths are kept
            sl.hist1[s] = sl.hist2[s] = init
            sl.hist_n[s] = 0
            sl.base[s] = facing_bases(cam, root[None], px[m : m + 1], w[m : m + 1], roles, size[t : t + 1])[0]
            self._geometry_dirty = True
            out.append((s, c))
        return out

    def _set_size(self, s: int, size: float) -> None:
        self._geometry_dirty = True
        bones, kps = person_offsets(self.skeleton, self.layout, size)
        self.slots.size[s] = size
        self.slots.bone[s] = bones
        self.slots.kpoff[s] = kps
        self.slots.kp_floor[s] = np.where(self._contact, self.roles.rest_height * size, 0.0)

    def _keep_known_heights(self, solved: np.ndarray) -> None:
        """Tracks whose stature the user gave (``config.heights``): the fitted segment scales change the exported
        height (size × scales), so the size is rescaled to keep size × scales at the given stature (whenever it
        drifts by more than 0.3%, so the offsets are re-uploaded only while the scales settle)."""
        known = self._known_heights
        if not known:
            return
        sl = self.slots
        for s in solved:
            want = known.get(int(sl.id[s]))
            if want is None:
                continue
            got = float(self.skeleton.stature(sl.size[s], sl.hist1[s]))
            if abs(got / want - 1.0) > 0.003:
                self._set_size(int(s), float(sl.size[s]) * want / got)

    def _refine_sizes(self, cand: Candidates, matches: np.ndarray) -> None:
        """Median of the ground-plane size over a track's first ``size_frames`` frames (paper §4.1, made robust)."""
        cfg, sl = self.config, self.slots
        if not (cfg.adapt_size and self.camera.has_extrinsics and len(matches)):
            return
        m = matches[:, 0]
        keep = ~sl.fixed_size[m] & (sl.age[m] - sl.size_from[m] < cfg.size_frames)
        slots, m_idx = matches[keep, 0], matches[keep, 1]
        if len(slots) == 0:
            return
        skel = self.skeleton
        est = size_from_ground(self.camera, cand.px[m_idx], cand.vis_w[m_idx], self.roles, skel.size_default,
                               (skel.size_min, skel.size_max))  # fmt: skip
        for s, e in zip(slots, est, strict=True):
            if np.isfinite(e):
                sl.size_samples[s].append(float(e))
                med = float(np.median(sl.size_samples[s]))
                if abs(med - sl.size[s]) > 0.003 * sl.size[s]:
                    self._set_size(int(s), med)

    def _self_calibrate(self, frame: Frame) -> None:
        """Feed the frame's candidates (with the ids of the tracks they matched) to the self-calibration and, every
        ``calibration_interval`` frames, use its latest estimate: the floor becomes the camera's world frame and
        the live tracks are sized anew."""
        if self.calibration is None:
            return
        cand = frame.candidates
        track = np.full(len(cand), -1, dtype=np.int64)
        solved = np.nonzero(frame.solve)[0]
        track[frame.det_of_slot[solved]] = self.slots.id[solved]
        self.calibration.add(cand.px, cand.vis_w, self.frame, track)
        # Estimate again once the evidence has grown by a quarter: updates thin out as the estimate settles, so
        # their cost (tens of ms) stays off most frames.
        count = self.calibration.sample_count
        if self.frame % self.config.calibration_interval != 0 or count < 1.25 * self._calibrated_at:
            return
        est = self.calibration.estimate()
        self._calibrated_at = count
        if est is None:
            return
        prev, self.floor = self.floor, est
        moved = prev is None or abs(est.camera_height / prev.camera_height - 1) > 0.02 or (
            np.degrees(np.arccos(np.clip(est.up_cam @ prev.up_cam, -1, 1))) > 0.5)  # fmt: skip
        cam = est.camera(self.calibration.base)
        focal_changed = cam.fx != self.camera.fx or cam.fy != self.camera.fy
        self.camera = cam
        self._geometry_dirty = True  # the floor plane
        if focal_changed:
            self.data.inputs.camera.assign(np.tile(cam.intrinsics.astype(np.float32), (self.capacity, 1)))
        if not moved:
            return
        # Tracks sized before the floor was known (or under a clearly different estimate) are sized again.
        sl = self.slots
        redo = (sl.id >= 0) & ~sl.fixed_size
        sl.size_from[redo] = sl.age[redo]
        for s in np.nonzero(redo)[0]:
            sl.size_samples[s] = []
