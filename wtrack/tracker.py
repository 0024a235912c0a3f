"""The multi-person tracker: counting, association, spawn/delete, and one batched solve per frame (paper §4).

Per frame:
1. sanitise the candidates (non-finite or off-image keypoints become missing; tiny candidates are dropped) and
   remove the lens distortion;
2. predict every live track at constant velocity, and project the prediction (one FK + projection launch);
3. associate tracks and candidates by Eq. 4 with the Hungarian method and a gate;
4. spawn a track for each unmatched candidate with score ≥ α and a visible torso: size, personalised skeleton,
   root by Eq. 2–3, facing;
5. solve Eq. 1 for all matched and new tracks in one launch (fixed iterations), warm-started at the prediction;
6. age unmatched tracks and delete those past ``max_age``.

Slot arrays have a fixed capacity on the Warp device; spawning and deleting flip a slot's use, and a full tracker
doubles its capacity.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from .association import associate, association_cost
from .camera import Camera
from .config import Solver, TrackerConfig
from .init import LayoutRoles, facing_bases, group_mean, root_from_torso, size_from_ground
from .kernels import SolveParams, forward_kinematics, project_keypoints, solve_gradient_ascent, solve_lm
from .kernels.solve_tiled import TILE, prepare_tiled, solve_lm_tiled
from .kernels.types import data_arrays
from .skeleton import DOF_SCALE, Skeleton, load_skeleton
from .slots import allocate, build_model, person_offsets
from .types import Detections, PersonState, TrackStatus


def pick_solver(config: TrackerConfig, model, device):
    """The launcher of the per-frame solve: gradient ascent, or LM — block-parallel on GPUs when the skeleton fits
    the tiles, one thread per person otherwise (the better choice on CPUs)."""
    if config.solver != Solver.LM:
        return solve_gradient_ascent
    if device.is_cuda and model.dof_count <= TILE and 2 * model.keypoint_count <= TILE:
        return solve_lm_tiled
    return solve_lm


class Tracker:
    """Tracks every articulated object (person) seen by one camera.

    Args:
        camera: the camera; its extrinsics, when given, enable ground-plane sizing and world-frame output.
        config: tracker settings (defaults, or ``TrackerConfig.paper()``).
        skeleton: a Skeleton, a skeleton file path or a shipped name; the default human skeleton when None.
        layout: the keypoint layout of the detections (``coco17``, ``body25``, ``halpe26``, ``coco18``, ...).
        device: Warp device (``"cpu"``, ``"cuda"``, ``"cuda:0"``); Warp's default when None.
    """

    def __init__(
        self,
        camera: Camera,
        config: TrackerConfig | None = None,
        *,
        skeleton: Skeleton | str | None = None,
        layout: str = "coco17",
        device: str | None = None,
        _data=None,
    ) -> None:
        if not isinstance(camera, Camera):
            raise TypeError(f"camera must be a wtrack.Camera, got {type(camera).__name__}")
        self.camera = camera
        self.skeleton = skeleton if isinstance(skeleton, Skeleton) else load_skeleton(skeleton)
        self.config = (config or TrackerConfig()).resolved(self.skeleton)
        self.layout = layout
        self.kp_sites = self.skeleton.layout_sites(layout)
        self.K = len(self.kp_sites)
        self.device = wp.get_device(device)
        self.roles = LayoutRoles.build(self.skeleton, layout)
        self.model = build_model(
            self.skeleton,
            layout,
            smooth_translation_scale=self.config.smooth_translation_scale,
            smooth_scale_step=self.config.smooth_scale_step,
            w_pose=self.config.w_pose,
            scale_prior_sd=self.config.scale_prior_sd,
            adapt_segments=self.config.adapt_segments,
            device=self.device,
        )
        self._scale_dofs = self.skeleton.dof_kind == DOF_SCALE
        self.params = SolveParams(
            iterations=self.config.iterations,
            w_limit=self.config.w_limit,
            w_pose=1.0,  # the pose-prior weights are folded into the model's dof_prior
            lm_lambda=self.config.lm_lambda,
            step=self.config.gradient_step,
        )
        self._solve = pick_solver(self.config, self.model, self.device)
        self.use_graphs = True
        # Pinned staging of the per-frame copies on CUDA; WTRACK_PINNED=0 uses plain assign()/numpy() (benchmarks).
        self.use_pinned = os.environ.get("WTRACK_PINNED", "1") != "0"
        self._ctx = None
        self._shared = _data is not None  # slots are a view into a batch's arrays: their number is fixed
        self._allocate(_data.person_capacity if _data is not None else self.config.capacity, _data)
        self.reset()

    # ---- slots -----------------------------------------------------------------------------------------------
    def _allocate(self, capacity: int, data=None) -> None:
        D, J = self.skeleton.dof_count, self.skeleton.joint_count
        self.data = data if data is not None else allocate(self.model, capacity, device=self.device)
        self._graphs: dict = {}  # CUDA graphs hold array pointers: recaptured after every allocation
        self._stages: dict = {}  # pinned host buffers for the per-frame copies (CUDA only)
        self._geometry_dirty = True
        self.data.camera.assign(np.tile(self.camera.intrinsics.astype(np.float32), (capacity, 1)))
        self.capacity = capacity
        self.slot_id = np.full(capacity, -1, dtype=np.int64)
        self.slot_age = np.zeros(capacity, dtype=np.int64)
        self.slot_tsu = np.zeros(capacity, dtype=np.int64)
        self.slot_size = np.zeros(capacity)
        self.slot_size_samples: list[list[float]] = [[] for _ in range(capacity)]
        self.slot_fixed_size = np.zeros(capacity, dtype=bool)
        self.slot_hist1 = np.zeros((capacity, D))
        self.slot_hist2 = np.zeros((capacity, D))
        self.slot_hist_n = np.zeros(capacity, dtype=np.int64)
        self.slot_base = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (capacity, 1))
        self.slot_bone = np.zeros((capacity, J, 3))
        self.slot_kpoff = np.zeros((capacity, self.K, 3))

    def _grow(self, needed: int) -> None:
        """Double the capacity until ``needed`` slots fit, keeping every live track's state."""
        new_cap = self.capacity
        while new_cap < needed:
            new_cap *= 2
        old = {k: v.numpy() for k, v in data_arrays(self.data).items()}
        host = {
            k: getattr(self, k)
            for k in (
                "slot_id",
                "slot_age",
                "slot_tsu",
                "slot_size",
                "slot_fixed_size",
                "slot_hist1",
                "slot_hist2",
                "slot_hist_n",
                "slot_base",
                "slot_bone",
                "slot_kpoff",
            )
        }
        samples = self.slot_size_samples
        cap = self.capacity
        self._allocate(new_cap)
        for name, arr in data_arrays(self.data).items():
            full = arr.numpy()
            full[:cap] = old[name]
            arr.assign(full)
        for k, v in host.items():
            getattr(self, k)[:cap] = v
        self.slot_size_samples[:cap] = samples

    def reset(self) -> None:
        """Forget every track (ids keep counting up: an id is never reused by this tracker)."""
        self.slot_id[:] = -1
        self.slot_hist_n[:] = 0
        self.frame = 0
        if not hasattr(self, "_next_id"):
            self._next_id = 0

    @classmethod
    def batch(cls, sequences, camera, config=None, **kw):
        """Track many keypoint sequences side by side in one set of arrays (see :class:`wtrack.batch.BatchTracker`).

        Returns, per sequence, the list of per-frame states; the same as tracking each sequence on its own.
        """
        from .batch import BatchTracker

        return BatchTracker.run(sequences, camera, config, **kw)

    @property
    def track_count(self) -> int:
        return int(np.sum(self.slot_id >= 0))

    # ---- per-frame input -------------------------------------------------------------------------------------
    def _prepare(self, det: Detections) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Sanitised, undistorted candidates: (px [M,K,2], conf [M,K], score [M], extent_px [M], source index [M])."""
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
        return px[keep], conf[keep], score[keep], extent[keep], src

    # ---- the frame -------------------------------------------------------------------------------------------
    def update(self, detections: Detections) -> list[PersonState]:
        """Track one frame. Returns the state of every live track (new, tracked and lost)."""
        if self._begin(detections):
            self._launch_predict()
        if self._middle():
            self._launch_solve()
        return self._end()

    # The frame in three host phases around two launches, so that a batch driver can run the launches once for
    # many trackers whose Data are views into one set of arrays (see wtrack.batch).
    def _begin(self, detections: Detections) -> bool:
        """Sanitise the candidates and upload the prediction. Returns whether the prediction must be projected."""
        px, conf, score, extent, src = self._prepare(detections)
        sizes_given = detections.size[src] if detections.size is not None else None
        live = np.nonzero(self.slot_id >= 0)[0]
        pred = self._predict()
        if len(live):
            self._upload_common(pred, live)
        self._ctx = dict(px=px, conf=conf, score=score, extent=extent, src=src, sizes=sizes_given, live=live)
        return len(live) > 0

    def _middle(self) -> bool:
        """Associate, spawn, and upload the solve's inputs. Returns whether anything is to be solved."""
        cfg = self.config
        c = self._ctx
        px, conf, score, extent, live = c["px"], c["conf"], c["score"], c["extent"], c["live"]
        M = len(px)
        pred = self._predict()
        matches = np.zeros((0, 2), dtype=np.int64)
        unmatched_det = list(range(M))
        pred_px = None
        if len(live):
            (pred_px,) = self._get(self.data.kp_px)
            root_z = np.maximum(pred[live, 2], 0.1)
            track_px = self.camera.focal * self.slot_size[live] / root_z
            cost = association_cost(pred_px[live], track_px, px, conf)
            pairs, unmatched_det, _ = associate(cost, cfg.gate)
            pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
            # A matched candidate with a very low score counts as a miss (paper §4.3).
            ok = score[pairs[:, 1]] >= cfg.min_track_score
            matches = np.stack([live[pairs[ok, 0]], pairs[ok, 1]], axis=1)
            unmatched_det = sorted(set(unmatched_det) | set(pairs[~ok, 1].tolist()))
        new_slots = np.array(self._spawn(px, conf, score, unmatched_det, c["sizes"]), dtype=np.int64).reshape(-1, 2)
        if len(new_slots):
            pred = self._predict()  # the spawn may have grown the slot arrays
        solve_pairs = np.concatenate([matches, new_slots])
        solve = np.zeros(self.capacity, dtype=bool)
        solve[solve_pairs[:, 0]] = True
        det_of_slot = np.full(self.capacity, -1, dtype=np.int64)
        det_of_slot[solve_pairs[:, 0]] = solve_pairs[:, 1]
        is_new = np.zeros(self.capacity, dtype=bool)
        is_new[new_slots[:, 0]] = True

        obs = np.zeros((self.capacity, self.K, 2))
        w = np.zeros((self.capacity, self.K))
        sigma = np.full(self.capacity, 10.0)
        solved = solve_pairs[:, 0]
        if len(solved):
            m_idx = solve_pairs[:, 1]
            obs[solved] = px[m_idx]
            w[solved] = conf[m_idx]
            sigma[solved] = np.maximum(cfg.sigma_fraction * extent[m_idx], 1.0)
        sigma_start = np.where(is_new, sigma * cfg.sigma_anneal_new, sigma)
        smooth = np.where(self.slot_hist_n >= 1, cfg.w_smooth, 0.0)
        start = np.where(is_new[:, None], self.slot_hist1, pred)  # new tracks: their initial pose
        d = self.data
        for arr, host in ((d.obs_px, obs), (d.obs_w, w), (d.sigma, sigma), (d.sigma_start, sigma_start),
                          (d.smooth_w, smooth), (d.dof, start), (d.dof_pred, start)):  # fmt: skip
            self._put(arr, host.astype(np.float32))
        self._upload_geometry()
        self._put(d.active, solve.astype(np.int32))
        c.update(pred=pred, pred_px=pred_px, matches=matches, solve=solve, det_of_slot=det_of_slot, is_new=is_new,
                 obs=obs, w=w)  # fmt: skip
        return bool(len(solved))

    def _end(self) -> list[PersonState]:
        """Read the solution back, age and delete tracks, and build the states."""
        cfg = self.config
        c = self._ctx
        d = self.data
        solve, det_of_slot, is_new, obs, w = c["solve"], c["det_of_slot"], c["is_new"], c["obs"], c["w"]
        pred, pred_px, src = c["pred"], c["pred_px"], c["src"]
        dof, joints, kp, energy = (a.astype(np.float64) for a in self._get(d.dof, d.joint_pos, d.kp_px, d.energy))

        lost = (self.slot_id >= 0) & ~solve
        self.slot_hist2 = np.where(solve[:, None] | lost[:, None], self.slot_hist1, self.slot_hist2)
        self.slot_hist1 = np.where(solve[:, None], dof, np.where(lost[:, None], pred, self.slot_hist1))
        self.slot_hist_n = np.where(solve, self.slot_hist_n + 1, self.slot_hist_n)
        self.slot_tsu = np.where(solve, 0, np.where(lost, self.slot_tsu + 1, self.slot_tsu))
        self.slot_age = np.where(self.slot_id >= 0, self.slot_age + 1, self.slot_age)
        dead = lost & (self.slot_tsu > cfg.max_age)
        self.slot_id[dead] = -1
        self._refine_sizes(c["px"], c["conf"], [(int(a), int(b)) for a, b in c["matches"]])

        residual = np.linalg.norm(kp - obs, axis=2)
        residual[w <= 0] = np.nan
        wsum = w.sum(1)
        confidence = np.where(wsum > 0, np.clip(energy / np.maximum(wsum, 1e-12), 0.0, 1.0), 0.0)
        out = []
        for s in np.nonzero(self.slot_id >= 0)[0]:
            if solve[s]:
                jc, kps, res, conf_s = joints[s], kp[s], residual[s], float(confidence[s])
                status = TrackStatus.NEW if is_new[s] else TrackStatus.TRACKED
                det_index = int(src[det_of_slot[s]])
            else:
                jc = joints[s] if pred_px is not None else np.zeros((self.skeleton.joint_count, 3))
                kps = pred_px[s] if pred_px is not None else np.zeros((self.K, 2))
                res, conf_s, status, det_index = np.full(self.K, np.nan), 0.0, TrackStatus.LOST, -1
            out.append(
                PersonState(
                    id=int(self.slot_id[s]),
                    status=status,
                    size=float(self.slot_size[s]),
                    dof=self.slot_hist1[s].copy(),
                    joints_cam=jc.copy(),
                    joints_world=self.camera.cam_to_world(jc) if self.camera.has_extrinsics else None,
                    keypoints_2d=kps.copy(),
                    residuals=res,
                    confidence=conf_s,
                    age=int(self.slot_age[s]),
                    time_since_update=int(self.slot_tsu[s]),
                    detection=det_index,
                    root_base=self.slot_base[s].copy(),
                )
            )
        out.sort(key=lambda p: p.id)
        self.frame += 1
        self._ctx = None
        return out

    # ---- launches (replayed CUDA graphs on GPU) ----------------------------------------------------------------
    def _predict_launches(self) -> None:
        forward_kinematics(self.model, self.data, dof=self.data.dof_pred)
        project_keypoints(self.model, self.data)

    def _solve_launches(self) -> None:
        self._solve(self.model, self.data, self.params)

    def _launch_predict(self) -> None:
        self._run_graph("predict", self._predict_launches)

    def _launch_solve(self) -> None:
        self._run_graph("solve", self._solve_launches)

    def _run_graph(self, name: str, launches) -> None:
        """Run ``launches``; on CUDA capture them once per slot allocation and replay the graph."""
        if not (self.device.is_cuda and self.use_graphs):
            launches()
            return
        graph = self._graphs.get(name)
        if graph is None:
            if self._solve is solve_lm_tiled:
                prepare_tiled(self.model, self.data)  # no allocation may happen inside the capture
            with wp.ScopedCapture(device=self.device) as capture:
                launches()
            graph = self._graphs[name] = capture.graph
        wp.capture_launch(graph)

    # ---- host <-> device -------------------------------------------------------------------------------------
    def _put(self, arr: wp.array, host: np.ndarray) -> None:
        """Upload ``host`` into ``arr``. On CUDA through a reused pinned buffer and an asynchronous copy (no
        temporary allocation); the buffer is not rewritten before the frame's next synchronising readback."""
        if not (arr.device.is_cuda and self.use_pinned):
            arr.assign(host)
            return
        stage = self._stage_buffer(arr)
        stage.numpy()[...] = host.reshape(stage.numpy().shape)
        wp.copy(arr, stage)

    def _get(self, *arrs: wp.array) -> list[np.ndarray]:
        """Download arrays (one synchronisation on CUDA)."""
        if not (arrs[0].device.is_cuda and self.use_pinned):
            return [a.numpy() for a in arrs]
        stages = [self._stage_buffer(a, read=True) for a in arrs]
        for st, a in zip(stages, arrs, strict=True):
            wp.copy(st, a)
        wp.synchronize_device(arrs[0].device)
        return [st.numpy().copy() for st in stages]

    def _stage_buffer(self, arr: wp.array, read: bool = False) -> wp.array:
        key = (id(arr), read)
        st = self._stages.get(key)
        if st is None or st.shape != arr.shape:
            st = self._stages[key] = wp.empty(arr.shape, dtype=arr.dtype, device="cpu", pinned=True)
        return st

    def _predict(self) -> np.ndarray:
        """Constant-velocity prediction of every slot's pose, [capacity, D]; a lost track's velocity decays."""
        vel = np.where((self.slot_hist_n >= 2)[:, None], self.slot_hist1 - self.slot_hist2, 0.0)
        vel[:, self._scale_dofs] = 0.0  # segment lengths are constants: predict no change
        decay = np.where(self.slot_tsu > 0, self.config.lost_velocity_decay, self.config.velocity_damping)
        return self.slot_hist1 + vel * decay[:, None]

    def _upload_common(self, pred: np.ndarray, live: np.ndarray) -> None:
        """Inputs the prediction's FK + projection needs: slot geometry and the predicted pose of live slots."""
        d = self.data
        active = np.zeros(self.capacity, dtype=np.int32)
        active[live] = 1
        self._upload_geometry()
        self._put(d.dof_pred, pred.astype(np.float32))
        self._put(d.active, active)

    def _upload_geometry(self) -> None:
        """Per-person skeletons change only at a spawn or a size refinement: upload them only then."""
        if self._geometry_dirty:
            d = self.data
            self._put(d.bone_offset, self.slot_bone.astype(np.float32))
            self._put(d.kp_offset, self.slot_kpoff.astype(np.float32))
            self._put(d.root_base, self.slot_base.astype(np.float32))
            self._geometry_dirty = False

    # ---- spawning and sizing ---------------------------------------------------------------------------------
    def _spawn(self, px, conf, score, candidates, sizes_given) -> list[tuple[int, int]]:
        """Create tracks for unmatched candidates with score ≥ α and a visible torso. Returns (slot, candidate)."""
        cfg = self.config
        if not candidates:
            return []
        cand = np.array(candidates, dtype=np.int64)
        vis_w = np.where(conf >= cfg.keypoint_threshold, conf, 0.0)
        _, up_ok = group_mean(px[cand], vis_w[cand], self.roles.upper)
        _, lo_ok = group_mean(px[cand], vis_w[cand], self.roles.lower)
        _, root_ok = group_mean(px[cand], vis_w[cand], self.roles.root)
        ok = (score[cand] >= cfg.alpha) & up_ok & lo_ok & root_ok
        cand = cand[ok]
        if len(cand) == 0:
            return []
        cpx, cw = px[cand], vis_w[cand]
        skel = self.skeleton
        prior = float(cfg.size) if cfg.size is not None else skel.size_default
        size = np.full(len(cand), prior)
        fixed = np.zeros(len(cand), dtype=bool)
        if cfg.adapt_size:
            if sizes_given is not None:
                given = sizes_given[cand]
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
            root = np.zeros((len(cand), 3))
            base = facing_bases(self.camera, np.array([[0.0, 0.0, 1.0]] * len(cand)), cpx, 0 * cw, self.roles, size)

        free = np.nonzero(self.slot_id < 0)[0]
        if len(free) < len(cand):
            if self._shared:
                raise RuntimeError(
                    f"batch capacity of {self.capacity} person slots per sequence is too small "
                    f"({len(cand) - len(free)} more needed); pass a larger capacity"
                )
            self._grow(self.capacity + len(cand) - len(free))
            free = np.nonzero(self.slot_id < 0)[0]
        out = []
        for i, m in enumerate(cand):
            s = int(free[i])
            self.slot_id[s] = self._next_id
            self._next_id += 1
            self.slot_age[s] = 0
            self.slot_tsu[s] = 0
            self.slot_hist_n[s] = 0
            self.slot_fixed_size[s] = fixed[i]
            self.slot_size_samples[s] = [] if fixed[i] or not np.isfinite(size[i]) else [float(size[i])]
            self._set_size(s, float(size[i]))
            init = np.zeros(skel.dof_count)
            init[0:3] = root[i]
            self.slot_hist1[s] = init
            self.slot_hist2[s] = init
            self.slot_base[s] = base[i]
            self._geometry_dirty = True
            out.append((s, int(m)))
        return out

    def _set_size(self, s: int, size: float) -> None:
        self._geometry_dirty = True
        bones, kps = person_offsets(self.skeleton, self.layout, size)
        self.slot_size[s] = size
        self.slot_bone[s] = bones
        self.slot_kpoff[s] = kps

    def _refine_sizes(self, px, conf, matches) -> None:
        """Median of the ground-plane size over a track's first ``size_frames`` frames (paper §4.1, made robust)."""
        cfg = self.config
        if not (cfg.adapt_size and self.camera.has_extrinsics and matches):
            return
        slots = np.array([s for s, _ in matches if not self.slot_fixed_size[s] and self.slot_age[s] < cfg.size_frames])
        if len(slots) == 0:
            return
        m_of = dict(matches)
        m_idx = np.array([m_of[s] for s in slots])
        vis_w = np.where(conf >= cfg.keypoint_threshold, conf, 0.0)
        skel = self.skeleton
        est = size_from_ground(
            self.camera, px[m_idx], vis_w[m_idx], self.roles, skel.size_default, (skel.size_min, skel.size_max)
        )
        for s, e in zip(slots, est, strict=True):
            if np.isfinite(e):
                self.slot_size_samples[s].append(float(e))
                med = float(np.median(self.slot_size_samples[s]))
                if abs(med - self.slot_size[s]) > 0.003 * self.slot_size[s]:
                    self._set_size(int(s), med)
