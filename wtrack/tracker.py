"""The multi-person tracker: counting, association, spawn/delete, and one batched solve per frame (paper §4).

Per frame, in three host phases around two launches (the public phase protocol that :mod:`wtrack.batch` drives
for many trackers at once):

1. :meth:`Tracker.begin` — sanitise the candidates (non-finite or off-image keypoints become missing; tiny
   candidates are dropped), remove the lens distortion, predict every live track (the frame's one prediction) and
   upload it; then the *predict* launch projects the prediction (:meth:`wtrack.launch.Launcher.predict`);
2. :meth:`Tracker.plan` — associate tracks and candidates by Eq. 4 (:mod:`wtrack.association`) plus, where the
   detections carry them, appearance descriptors (:mod:`wtrack.appearance`); re-identify dormant tracks; spawn a
   tentative track for each unmatched candidate with score ≥ α (on the detector's own score scale) and a visible
   torso (sizing §4.1 in :mod:`wtrack.sizing`, placement §4.2 in :mod:`wtrack.placement`), and upload the solve's
   inputs; then the *solve* launch fits Eq. 1 for all matched and new tracks (:func:`wtrack.kernels.solve`),
   warm-started at the prediction;
3. :meth:`Tracker.finish` — read the solution back, age unmatched tracks (lost, then dormant, then deleted), drop
   tentative tracks missed once and ghosts, confirm tentative tracks (taking a lost or dormant track's id where they
   continue it, else a new id), merge duplicates, refine sizes and appearance, and return the states of the
   confirmed tracks.

Slot arrays have a fixed capacity on the Warp device; spawning and deleting flip a slot's use, and a full tracker
doubles its capacity.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np
import warp as wp
from scipy.spatial.transform import Rotation

from .appearance import PART_BINS, PARTS
from .appearance import distance as appearance_distance
from .association import associate, association_cost, overlap_cost
from .calibration import SelfCalibration
from .camera import Camera
from .config import TrackerConfig
from .kernels import Data, DofKind, SolveParams, make_data
from .launch import Launcher, Transfer
from .limbs import limb_chains, mirrored_limbs
from .model import (
    config_prior,
    config_stature_prior,
    contact_keypoints,
    model_for_config,
    person_offsets,
    segment_information,
)
from .placement import facing_bases, root_from_torso
from .roles import LayoutRoles, group_mean
from .sizing import size_from_ground
from .skeleton import Skeleton, load_skeleton, matrix_to_quat
from .slots import MAX_SIZE_SAMPLES, Slots
from .smoothing import OneEuro
from .swaps import SWAP_RUN, apply_swaps, find_swaps, side_groups
from .types import Detections, PersonState, TrackStatus


@dataclass
class Candidates:
    """A frame's usable detections, sanitised and undistorted (M candidates).

    Attributes:
        px: keypoints [px], [M, K, 2]. conf: confidences in [0, 1] (0 = missing), [M, K].
        vis_w: confidences of the visible keypoints (≥ ``keypoint_threshold``), 0 elsewhere, [M, K].
        score: detection scores, [M]. extent: pixel extent of the visible keypoints [px], [M].
        source: index of each candidate in the frame's Detections, [M]. sizes: caller-given sizes [m] or None.
        appearance: appearance descriptors [M, F], or None (keypoint input).
        occluder: the candidate whose box covers this one's (this one has fewer visible keypoints), -1 if none, [M].
    """

    px: np.ndarray
    conf: np.ndarray
    vis_w: np.ndarray
    score: np.ndarray
    extent: np.ndarray
    source: np.ndarray
    sizes: np.ndarray | None
    appearance: np.ndarray | None = None
    occluder: np.ndarray | None = None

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
        hypotheses: (track's slot, spare slot solving it from another start), [n, 2]: new tracks' start hypotheses,
            then the locked tracks' recovery solves.
        recovering: the locked tracks' slots among them, [r].
        margins: each hypothesis' margin, the fraction of Σw by which its energy must exceed the track's, [n].
        limb_prev: for the limb checks' spare slots (the last rows of ``hypotheses``), the track's previous pose with
            the same limb mirrored [m, rad], [l, D]: the motion history of a track that takes the mirrored limb.
        obs, w: the keypoints [px] and confidences each slot is fitted to, [S, K, 2] and [S, K].
        sigma: the fit term's σ of each slot [px], [S].
        confirmed: slots whose tentative track was confirmed this frame under a new id, [S] bool.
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
    recovering: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    margins: np.ndarray | None = None
    limb_prev: np.ndarray | None = None
    obs: np.ndarray | None = None
    w: np.ndarray | None = None
    sigma: np.ndarray | None = None
    confirmed: np.ndarray | None = None

    @property
    def needs_prediction(self) -> bool:
        """Whether the predict launch must run before :meth:`Tracker.plan`."""
        return len(self.live) > 0

    @property
    def needs_solve(self) -> bool:
        """Whether the solve launch must run before :meth:`Tracker.finish` (after :meth:`Tracker.plan`)."""
        return self.solve is not None and bool(self.solve.any())


TENTATIVE_KEY = 1 << 40
"""Tentative tracks carry internal keys from here up (never shown): their id comes at confirmation."""

REFERENCE_SCORE = 0.6
"""Detectors whose matched candidates score at least this (median) keep the thresholds as they are; below it they
are scaled by median / REFERENCE_SCORE (``TrackerConfig.score_calibration``). Scaling already from 0.85 (the
median on wtrack eval at realistic noise) let people half in view spawn a few frames earlier there, sized from
that partial view (walk: 43 → 47 mm MPJPE)."""

WHOLE_FRACTION = 0.7
"""Only candidates showing this fraction of their keypoints calibrate the score scale: a person half in view or half
hidden scores low for that reason, not for the detector's."""

DORMANT_GATE_GROWTH = 0.03
"""Per frame unseen beyond ``max_age``, a dormant track's association gate widens by this fraction (up to 3×): the
longer unseen, the further the person may be from the prediction. 0.05-0.12 were tried: no more coverage on wtrack
eval's hide scene at heavy noise (85-86%), and a switch there at 0.05 and 0.12."""

MIN_SCORE_SCALE = 0.2
"""The score thresholds are never scaled below this: α = 0.5 stays ≥ 0.1, under which scores are noise for any
detector."""

HYPOTHESIS_MARGIN = 0.05
"""A start hypothesis replaces a new track's fit when its E is larger by this fraction of Σw (the largest E)."""

LIMB_MARGIN = 0.005
"""A limb check's mirrored limb wins when its E is larger by this fraction of Σw. Measured with LIMB_CONFIRM, three
draws of wtrack eval's 15 scenes at realistic noise: 0 / 0.0025 / 0.005 / 0.01 gave MPJPE 68.3 / 68.7 / 68.8 / 69.0
mm, acceleration error 15.4 / 14.8 / 14.8 / 14.8 mm/frame² (69.8 and 14.7 without the checks)."""

LIMB_CONFIRM = 2
"""Checks of a (track, limb) pair in a row the mirror must win before the track takes it (one frame's energy is a
weak witness of a limb's sign in depth)."""

LOCK_SIGMAS = 2.0
"""A keypoint whose residual exceeds this many σ is outside the robust fit term's reach (its pull is e⁻⁴ ≈ 2%)."""
LOCK_CONFIDENCE = 0.5
"""Only keypoints at least this confident count as locked out (a doubtful one may rightly be ignored)."""
LOCK_KEYPOINTS = 2
"""A fit with at least this many locked-out keypoints counts as locked (a lone outlier is the detector's)."""
LOCK_FRAMES = 2
"""Consecutive locked frames before a recovery solve is tried (a one-frame limb swap is not followed)."""
SETTLED_AGE = 5
"""Frames a track must have been followed before it counts as settled (``TrackerConfig.settled_iterations``)."""
RECOVERY_ANNEAL = 3.0
"""A recovery solve starts with σ this many times wider, narrowing over the first half of the iterations."""
SEGMENT_WARMUP_FRAMES = 15
"""A track's first fits hold its segment lengths: started from the rest pose with σ annealed they are its least
settled, and as the first evidence they would weigh the most (wtrack eval's zero-noise squat: 114 → 58 mm; over
three noise seeds at low and realistic noise the mean moved by < 0.4 mm)."""
HELD_FRAMES = 1.0e4
"""Frames of evidence that stand for "held" (``TrackerConfig.segment_pose_gate``): a track whose last fit had an
atypical pose keeps its segment lengths as if they rested on this many frames."""

NEUTRAL_APPEARANCE = 0.25
"""The appearance distance a pair is charged where either side has no descriptor yet: the typical distance of one
person to themselves, so that neither side is favoured."""
UPRIGHT_FRACTION = 0.95
"""A fit whose top joint stands this fraction of its rest height above its lowest joint counts as upright."""


FILTER_NOISE = 0.015
"""Keypoint noise (median reprojection error over the projected size) at and above which the output filter runs
at its configured cutoffs (measured on wtrack eval, median over tracks: realistic noise 0.0145, low 0.0075, heavy
0.029, none 0.005)."""
FILTER_MAX_SCALE = 4.0
"""The most the output filter's cutoffs are raised for clean keypoints."""
FILTER_NOISE_RATE = 0.1
"""Per-frame rate of the running keypoint noise (an exponential mean over about ten frames)."""


def _subset(cand: Candidates, cols: np.ndarray) -> Candidates:
    """The candidates ``cols`` of ``cand`` (occluder indices renumbered, -1 where the occluder is not among them)."""
    if len(cols) == len(cand) and np.array_equal(cols, np.arange(len(cand))):
        return cand
    occ = None
    if cand.occluder is not None:
        where = np.full(len(cand), -1, dtype=np.int64)
        where[cols] = np.arange(len(cols))
        o = cand.occluder[cols]
        occ = np.where(o >= 0, where[np.maximum(o, 0)], -1)
    pick = lambda a: None if a is None else a[cols]  # noqa: E731
    return Candidates(cand.px[cols], cand.conf[cols], cand.vis_w[cols], cand.score[cols], cand.extent[cols],
                      cand.source[cols], pick(cand.sizes), pick(cand.appearance), occ)  # fmt: skip


def occluders(lo: np.ndarray, hi: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """For each of M candidates, the candidate that occludes it, -1 where none: one whose box of visible keypoints
    covers at least 30% of this one's box, is at least half as large, and shows more keypoints (an occluded person
    loses keypoints to the one in front).

    Args:
        lo, hi: box corners of the visible keypoints [px], [M, 2] (inf where fewer than one is visible).
        visible: visible keypoint counts, [M].
    Returns:
        [M] int64.
    """
    M = len(lo)
    out = np.full(M, -1, dtype=np.int64)
    if M < 2:
        return out
    ok = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
    lo, hi = np.where(ok[:, None], lo, 0.0), np.where(ok[:, None], hi, 0.0)
    area = np.prod(np.maximum(hi - lo, 0.0), axis=1)
    inter = np.prod(np.maximum(np.minimum(hi[:, None], hi[None]) - np.maximum(lo[:, None], lo[None]), 0.0), axis=2)
    cover = inter / np.maximum(area[:, None], 1e-9)  # [m, n]: how much of m's box n covers
    cand = (cover >= 0.3) & (area[None] >= 0.5 * area[:, None]) & (visible[None] > visible[:, None])
    cand &= ok[:, None] & ok[None] & ~np.eye(M, dtype=bool)
    score = np.where(cand, cover, -1.0)
    best = score.argmax(1)
    has = score[np.arange(M), best] > 0
    out[has] = best[has]
    return out


def hypothesis_poses(skeleton: Skeleton) -> list[tuple[np.ndarray, bool]]:
    """Other starts for new tracks, (pose with root DOFs zero, turned about up by 180°): a deep bend of hips and knees
    with the trunk forward, and the standing pose facing the other way, for skeletons that have those joints (the
    human); none otherwise. The facing chosen from the first frame's keypoints can be backwards for a person seen
    side-on through noisy face keypoints (a walker entering at the image edge: 245 against 60 mm, then never
    recovered), and the kinematics of walking (knees bend one way only) tell the two apart in the fit."""
    names = {n: i for i, n in enumerate(skeleton.dof_names)}
    need = ("l_hip.rx", "r_hip.rx", "l_knee.r", "r_knee.r", "spine.rx")
    if not all(n in names for n in need):
        return []
    bent = np.zeros(skeleton.dof_count)
    for side in ("l", "r"):
        bent[names[f"{side}_hip.rx"]] = -1.5
        bent[names[f"{side}_knee.r"]] = 1.6
    bent[names["spine.rx"]] = 0.3
    return [(np.clip(bent, skeleton.dof_lower, skeleton.dof_upper), False), (np.zeros(skeleton.dof_count), True)]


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
        self._limbs = limb_chains(self.skeleton)
        self._side_groups = side_groups(list(self.skeleton.layouts[layout]))
        # A locked track is solved again with the bent start's hips and knees: a thigh mirrored in depth is out of the
        # solver's reach from where it is (it would have to swing through the image plane); the trunk's bend added to
        # them changed nothing on wtrack eval.
        self._recovery_start = None
        if self._hyp_poses:
            bent = self._hyp_poses[0][0]
            trunk = np.array([n.startswith("spine") for n in self.skeleton.dof_names])
            self._recovery_start = (bent, np.flatnonzero((bent != 0) & ~trunk))
        self._scale_dofs = self.skeleton.dof_kind == DofKind.SCALE
        # Segment lengths as a recursive least-squares estimate (TrackerConfig.segment_memory): the scales'
        # smoothness weight per frame of evidence is the information a frame carries about them.
        self._segment_info = None
        self._segment_prior = None
        info = None
        if c.segment_memory > 0 and c.adapt_segments and c.w_smooth > 0 and self._scale_dofs.any():
            try:
                with np.errstate(all="ignore"):
                    info = segment_information(self.model, self.skeleton, layout, self.params, c.sigma_fraction,
                                               self.device, config_stature_prior(self.skeleton, c))  # fmt: skip
            except np.linalg.LinAlgError:
                info = None
            if info is not None and not (np.all(np.isfinite(info)) and np.all(info < 1e12)):
                info = None  # a degenerate skeleton (absurd lengths) keeps the fixed smoothness
        if info is not None:
            # A width's frames are not independent evidence (each fit lands on the same trade-off against a turn in
            # depth): they count as a fraction of a frame (TrackerConfig.width_evidence).
            info = np.where(self.skeleton.dof_width, info * c.width_evidence, info)
            smooth = self.model.arrays.dof_smooth.numpy()
            smooth[self._scale_dofs] = info[self._scale_dofs] / c.w_smooth
            self.model.arrays.dof_smooth.assign(smooth)
            self._segment_info = info[self._scale_dofs]
            self._segment_table = self.model.arrays.dof_prior.numpy()[self._scale_dofs].astype(np.float64)
            prior = config_prior(self.skeleton, c)
            if prior is not None:
                self._segment_prior = (prior, prior.dof_indices(self.skeleton.dof_names))
        self._filter = None
        if c.output_filter:
            self._filter = OneEuro(c.filter_cutoff, c.filter_beta, c.fps)
        # The root's translation is reported as fitted: it jitters little (floor contact and smoothness hold it: 14
        # mm/frame² acceleration error on wtrack eval at realistic noise, against 47 for the joints) and filtering it
        # lagged walkers by 4 mm.
        # The segment scales too where they are estimated over the frames (segment_memory): that estimate is a
        # filter already, and the output filter's lag on it would report (and export) other lengths than the fit's.
        as_fitted = self.skeleton.dof_kind == DofKind.TRANSLATION
        if self._segment_info is not None:
            as_fitted |= self._scale_dofs
        self._filtered_dofs = np.flatnonzero(~as_fitted)
        rest = self.skeleton.rest_joint_positions(1.0)[:, 1]
        self._upright_extent = (int(np.argmax(rest)), float(rest.max() - rest.min()))  # top joint, its rest height
        self.transfer = Transfer()
        self._shared = shared_data is not None
        self._ids_issued = 0
        self._keys_issued = 0
        self.recoveries = 0
        """How many times a locked track's fit was replaced by its recovery solve (see ``_recovery``)."""
        self.limb_flips = 0
        """Tracks that took a mirrored limb from a limb check (see ``TrackerConfig.limb_checks``)."""
        self._limb_turn = -1  # the last (track, limb) pair checked, in turn (see _limb_checks)
        self._limb_checked: tuple[int, int] | None = None  # this frame's (track slot, limb)
        self._limb_wins: dict[tuple[int, int], int] = {}  # (track id, limb) → checks won in a row
        self._scores: deque[float] = deque(maxlen=300)  # scores of candidates matched to confirmed tracks
        self._score_scale = 1.0
        self._frame_best: deque[float] = deque(maxlen=30)  # each frame's best candidate score
        self.launcher: Launcher | None = None
        capacity = shared_data.person_capacity if shared_data is not None else c.capacity
        self.slots = Slots.empty(capacity, self.skeleton.dof_count, self.skeleton.joint_count, self.K)
        self._attach(shared_data if shared_data is not None else make_data(self.model, capacity, self.device))
        self.calibration: SelfCalibration | None = None
        if c.self_calibrate and not camera.has_extrinsics and len(self.roles.upright) >= 2:
            self.calibration = SelfCalibration(camera, self.roles, c.mean_size(self.skeleton),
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
        self.slots.tentative[:] = False
        self.slots.out_id[:] = -1
        self.frame = 0
        self._limb_turn, self._limb_checked, self._limb_wins = -1, None, {}

    @property
    def track_count(self) -> int:
        """Tracks reported now (new, tracked and lost; dormant ones waiting for re-identification not counted)."""
        return len(self._reported())

    def _reported(self) -> np.ndarray:
        """Live slots that are reported: matched, or unmatched for at most ``max_age`` frames."""
        live = self.slots.live()
        return live[(self.slots.time_since_update[live] <= self.config.max_age) & ~self.slots.tentative[live]]

    @property
    def ids_issued(self) -> int:
        """How many track ids this tracker has handed out (ids are 0, 1, ... and never reused)."""
        return self._ids_issued

    # ---- the frame -------------------------------------------------------------------------------------------
    def update(self, detections: Detections) -> list[PersonState]:
        """Track one frame. Returns the state of every reported track: confirmed (tentative ones are not) and new,
        tracked, or lost for at most ``max_age`` frames (dormant ones are not)."""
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
        reacquired = np.zeros(0, dtype=np.int64)
        tsu = self.slots.time_since_update[frame.live]
        live = frame.live[tsu <= cfg.max_age]
        recent = frame.live[(tsu > cfg.max_age) & (tsu <= cfg.max_age + cfg.dormant_match_frames)]
        dormant = frame.live[tsu > cfg.max_age]
        if len(frame.live):
            (frame.pred_px,) = self.transfer.get(self.data.kp_px)
        # A matching cascade: reported tracks first, against every candidate; then tracks dormant for a short while,
        # against the candidates left, their gate widening with the time unseen — so a person seen only in part
        # (their head above an occluder) is followed through an occlusion, but never takes a candidate a reported
        # track explains.
        if len(live):
            matches, unmatched = self._match(live, cand, np.arange(len(cand)), frame.pred, [frame.pred_px], 1.0)
        # Whole candidates (a torso to place a track by) go to re-identification first, which restarts a dormant
        # track from a placed pose (measured better than stage two's warm start: a walker back after 1.5 s, 17.9
        # against 24.1 mm over the frames after the gap); stage two then takes what is left — partial candidates,
        # and whole ones re-identification placed too far (a partly hidden person's torso misjudges the depth).
        revived = np.array(self._revive(cand, unmatched, dormant), dtype=np.int64).reshape(-1, 2)
        unmatched = [m for m in unmatched if m not in set(revived[:, 1].tolist())]
        recent = recent[~np.isin(recent, revived[:, 0])]
        if len(recent) and unmatched:
            # (A second hypothesis, the person walking on as when last seen, was tried: on wtrack eval's return scene
            # it matched a false candidate to the dormant walker, who then came back under a new id.)
            widen = np.minimum(1.0 + DORMANT_GATE_GROWTH * (self.slots.time_since_update[recent] - cfg.max_age), 3.0)
            more, unmatched = self._match(recent, cand, np.array(unmatched), frame.pred, [frame.pred_px], widen)
            matches = np.concatenate([matches, more])
            reacquired = more[:, 0]
        new = np.array(self._spawn(cand, unmatched), dtype=np.int64).reshape(-1, 2)
        hyp = self._hypotheses(new)
        rec = self._recovery(matches, frame.pred, len(hyp))
        limb, frame.limb_prev = self._limb_checks(matches, frame.pred, len(hyp) + len(rec))
        frame.margins = np.concatenate([np.full(len(hyp) + len(rec), HYPOTHESIS_MARGIN),
                                        np.full(len(limb), LIMB_MARGIN)])  # fmt: skip
        hyp = np.concatenate([hyp, rec, limb])
        new = np.concatenate([new, hyp[:, [1, 2]]]) if len(hyp) else new
        frame.hypotheses = hyp[:, :2]
        frame.recovering = rec[:, 0]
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
        self._undo_swaps(frame, matches, cand)
        sigma[solved] = np.maximum(cfg.sigma_fraction * cand.extent[m_idx], 1.0)
        frame.sigma = sigma
        # A dormant track matched again (by the widened gate) starts with σ annealed as a new track does: its
        # keypoints may be further from the prediction than the robust fit term reaches at σ.
        anneal = fresh.copy()
        anneal[reacquired] = True
        sigma_start = np.where(anneal, sigma * cfg.sigma_anneal_new, sigma)
        if len(rec):
            sigma_start[rec[:, 1]] = sigma[rec[:, 1]] * RECOVERY_ANNEAL
        if len(limb):  # a mirrored limb is solved in its own basin: the narrow σ the track has
            sigma_start[limb[:, 1]] = sigma[limb[:, 1]]
        iters = np.zeros(S, dtype=np.int32)  # 0: the solve's full count
        if cfg.settled_iterations:
            # Matched tracks seen in the last frame (a coasting one's prediction is further off), old enough; plan
            # leaves time_since_update as the last frame left it (finish updates it).
            m = matches[:, 0]
            m = m[(self.slots.time_since_update[m] == 0) & (self.slots.age[m] >= SETTLED_AGE)]
            settled = np.zeros(S, dtype=bool)
            settled[m] = True
            settled &= ~anneal
            settled[np.concatenate([rec[:, 0], limb[:, 0]]).astype(np.int64)] = False  # compared: a fair contest
            iters[settled] = cfg.settled_iterations
        smooth = np.where(self.slots.hist_n >= 1, cfg.w_smooth, 0.0)
        start = np.where(fresh[:, None], self.slots.hist1, frame.pred)  # new tracks: their initial pose
        toward = start.copy()  # what the smoothness pulls toward: the prediction, a new track's start
        if len(rec):  # a recovery solve starts elsewhere but is measured against its track's own prediction
            toward[rec[:, 1]] = frame.pred[rec[:, 0]]
        inp, put = self.data.inputs, self.transfer.put
        evidence = self._segment_evidence(toward)
        if evidence is not None:
            put(inp.scale_w, evidence.astype(np.float32))
        for arr, host in ((inp.obs_px, frame.obs), (inp.obs_w, frame.w), (inp.sigma, sigma),
                          (inp.sigma_start, sigma_start), (inp.smooth_w, smooth), (self.data.dof, start),
                          (inp.dof_pred, toward)):  # fmt: skip
            put(arr, host.astype(np.float32))
        self._upload_geometry()
        put(inp.active, frame.solve.astype(np.int32))
        put(inp.iterations, iters)
        return frame.needs_solve

    def finish(self, frame: Frame) -> list[PersonState]:
        """Phase 3: read the solution back, age and delete tracks, refine sizes, and build the states."""
        cfg, sl = self.config, self.slots
        solve = frame.solve
        d = self.data
        solved_size = sl.size.copy()  # the geometry the solve used (sizing below may refine it)
        dof, joints, kp, energy, quats = (a.astype(np.float64) for a in self.transfer.get(
            d.dof, d.kin.joint_pos, d.kp_px, d.energy, d.kin.joint_rot))  # fmt: skip
        switched = []
        limb_won: dict[int, int] = {}  # track slot → its winning limb check's row
        if frame.hypotheses is not None and len(frame.hypotheses):
            # A new track keeps whichever start explained its keypoints best; the hypothesis slots are free again.
            wsum = frame.w.sum(1)
            limb_from = len(frame.hypotheses) - len(frame.limb_prev)
            key, confirmed, limb_wins = None, False, False
            if self._limb_checked is not None:
                key = (int(sl.id[self._limb_checked[0]]), self._limb_checked[1])
                confirmed = self._limb_wins.get(key, 0) + 1 >= LIMB_CONFIRM
            for row, (s_, h) in enumerate(frame.hypotheses):
                # Only a clearly better fit wins: where both explain the keypoints alike the depth is truly
                # ambiguous, and the standing start is the likelier (measured on wtrack eval).
                if energy[h] > energy[s_] + frame.margins[row] * wsum[s_]:
                    if row >= limb_from:
                        limb_wins = True
                        if not confirmed:
                            continue
                        limb_won[s_] = row - limb_from
                    dof[s_], joints[s_], kp[s_], energy[s_], quats[s_] = dof[h], joints[h], kp[h], energy[h], quats[h]
                    switched.append(s_)
                    if not np.array_equal(sl.base[s_], sl.base[h]):  # the turned start: its pose is about its base
                        sl.base[s_] = sl.base[h]
                        self._geometry_dirty = True
            if key is not None:  # a run of wins counts on; a loss, or the mirror taken, ends it
                if confirmed or not limb_wins:
                    self._limb_wins.pop(key, None)
                else:
                    self._limb_wins[key] = self._limb_wins.get(key, 0) + 1
            h = frame.hypotheses[:, 1]
            solve = solve.copy()
            solve[h] = False
            frame.solve, frame.det_of_slot[h], frame.is_new[h] = solve, -1, False
            sl.hist_n[h] = 0
        residual = np.linalg.norm(kp - frame.obs, axis=2)  # [px], [S, K] (NaN where unobserved: below)
        # Keypoints the fit leaves beyond the robust term's reach, frame after frame: the track is locked (tried again
        # from an annealed σ next frame, see _recovery).
        if cfg.recover_locked:
            far = residual > LOCK_SIGMAS * frame.sigma[:, None]
            n_far = (far & (frame.w >= LOCK_CONFIDENCE)).sum(1)
            sl.locked = np.where(solve, np.where(n_far >= LOCK_KEYPOINTS, sl.locked + 1, 0), sl.locked)
        # A tentative track missed once is dropped (most false detections do not repeat frame after frame).
        drop = (sl.id >= 0) & sl.tentative & ~solve
        sl.id[drop], sl.tentative[drop] = -1, False
        lost = (sl.id >= 0) & ~solve
        # Where a track was and how it moved when it lost its detections: re-identification extrapolates from it.
        newly_lost = lost & (sl.time_since_update == 0)
        sl.loss_root[newly_lost] = sl.hist1[newly_lost, 0:3]
        sl.loss_vel[newly_lost] = np.where((sl.hist_n[newly_lost] >= 2)[:, None],
                                           sl.hist1[newly_lost, 0:3] - sl.hist2[newly_lost, 0:3], 0.0)  # fmt: skip
        sl.hist2 = np.where(solve[:, None] | lost[:, None], sl.hist1, sl.hist2)
        sl.hist1 = np.where(solve[:, None], dof, np.where(lost[:, None], frame.pred, sl.hist1))
        if limb_won:
            # A track that took a mirrored limb moves on as if it had always held it: its previous pose mirrored
            # alike, so that the prediction carries its velocity, not the jump.
            won = np.array(list(limb_won), dtype=np.int64)
            sl.hist2[won] = frame.limb_prev[list(limb_won.values())]
            self.limb_flips += len(won)
        if len(frame.recovering):
            # A track recovered from a locked fit moved by the jump out of its wrong minimum, not by its motion: it
            # predicts no velocity from it.
            back = np.intersect1d(frame.recovering, np.array(switched, dtype=np.int64))
            sl.hist2[back] = sl.hist1[back]
            sl.locked[back] = 0
            self.recoveries += len(back)
        self._count_segment_evidence(np.nonzero(solve)[0])
        sl.hist_n = np.where(solve, sl.hist_n + 1, sl.hist_n)
        sl.time_since_update = np.where(solve, 0, np.where(lost, sl.time_since_update + 1, sl.time_since_update))
        sl.age = np.where(sl.id >= 0, sl.age + 1, sl.age)
        sl.id[lost & (sl.time_since_update > cfg.max_age + cfg.reid_frames)] = -1
        sl.hits = np.where(solve, sl.hits + 1, sl.hits)
        self._prune(lost)
        self._update_appearance(frame.candidates, frame.det_of_slot, solve)
        frame.confirmed = self._confirm(solve)
        self._merge(kp, frame.w, solve)
        self._refine_sizes(frame.candidates, frame.matches, joints)
        self._keep_known_heights(np.nonzero(solve)[0])
        self._self_calibrate(frame)
        confirmed_solved = np.nonzero(solve & (sl.id >= 0) & ~sl.tentative)[0]
        m = frame.det_of_slot[confirmed_solved]
        whole = (frame.candidates.vis_w[m] > 0).mean(1) >= WHOLE_FRACTION
        self._scores.extend(frame.candidates.score[m[whole]].tolist())
        if self.observation_log is not None:
            for s in confirmed_solved:
                self.observation_log.add(self.frame, sl.id[s], frame.obs[s], frame.w[s], frame.sigma[s],
                                         (float(sl.size[s]), sl.bone[s].copy(), sl.kpoff[s].copy(), sl.base[s].copy(),
                                          sl.kp_floor[s].copy()), fit=sl.hist1[s])  # fmt: skip

        residual[frame.w <= 0] = np.nan
        wsum = frame.w.sum(1)
        confidence = np.where(wsum > 0, np.clip(energy / np.maximum(wsum, 1e-12), 0.0, 1.0), 0.0)
        src = frame.candidates.source
        out = []
        reported = self._reported()
        # Per person only what differs: the world joints and statures of everyone reported in one call each.
        shown = joints[reported] if frame.pred_px is not None else np.where(
            solve[reported][:, None, None], joints[reported], 0.0)  # fmt: skip
        shown_dof = sl.hist1[reported].copy()
        if self._filter is not None:
            noise = self._keypoint_noise(residual[reported], frame.sigma[reported])
            shown_dof, shown, quats = self._filter_output(reported, solve, switched, noise, shown_dof, shown, quats,
                                                          solved_size)  # fmt: skip
        worlds = self.camera.cam_to_world(shown) if self.camera.has_extrinsics else None
        statures = self.skeleton.stature(sl.size[reported], shown_dof)
        for r, s in enumerate(reported):
            if solve[s]:
                jc, kps, res, conf_s = shown[r], kp[s], residual[s], float(confidence[s])
                new = frame.confirmed[s] or (frame.is_new[s] and cfg.confirm_frames <= 1)
                status = TrackStatus.NEW if new else TrackStatus.TRACKED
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
                    dof=shown_dof[r],
                    joints_cam=jc.copy(),
                    joints_world=worlds[r] if worlds is not None else None,
                    keypoints_2d=kps.copy(),
                    residuals=res,
                    confidence=conf_s,
                    age=int(sl.age[s]),
                    time_since_update=int(sl.time_since_update[s]),
                    detection=det_index,
                    root_base=sl.base[s].copy(),
                    stature=float(statures[r]),
                    joint_quats=quats[s].copy() if frame.pred_px is not None or solve[s] else None,
                )
            )
        out.sort(key=lambda p: p.id)
        self.frame += 1
        return out

    def _keypoint_noise(self, residual: np.ndarray, sigma: np.ndarray) -> np.ndarray:
        """Each row's median reprojection error [px] over the person's projected size [px] (σ / sigma_fraction);
        ``residual`` [n, K] (NaN where unobserved), ``sigma`` [n]. NaN where fewer than 3 keypoints were seen."""
        finite = np.isfinite(residual)
        seen = finite.sum(1)
        # The (lower) median of the finite values: unobserved ones sort last (np.nanmedian costs 0.5 ms a call).
        ordered = np.sort(np.where(finite, residual, np.inf), axis=1)
        med = np.take_along_axis(ordered, np.maximum(seen - 1, 0)[:, None] // 2, axis=1)[:, 0]
        med = np.where(seen >= 3, med, np.nan)
        return med * self.config.sigma_fraction / np.maximum(sigma, 1e-9)

    def _filter_output(self, reported: np.ndarray, solve: np.ndarray, switched: list[int], noise: np.ndarray,
                       dof: np.ndarray, joints: np.ndarray, quats: np.ndarray,
                       size: np.ndarray) -> tuple[np.ndarray, ...]:  # fmt: skip
        """The reported poses through the output filter (:mod:`wtrack.smoothing`).

        The cutoffs rise where the keypoints are clean: a track's running keypoint noise (``noise``, the median
        reprojection error over the projected size) below ``FILTER_NOISE`` scales them by (FILTER_NOISE / noise)²,
        up to ×4. A fixed filter strong enough for a phone detector's jitter lags a clean detector's fast motion
        (nine wtrack eval scenes, low noise: MPJPE 67.5 → 72.3 mm at the realistic setting's cutoffs; 68.2 at four
        times them).

        Args:
            reported: the reported slots, [n]; ``solve``: slots fitted this frame, [S]; ``switched``: slots whose
                fit jumped to another start (hypotheses, recovery), where the filter restarts; ``noise``: this
                frame's keypoint noise of the reported slots, [n] (NaN where not measured).
            dof, joints: the reported poses [n, D] and joint positions [n, J, 3] (camera frame); ``quats``: every
                slot's joint orientations [S, J, 4] (x, y, z, w); ``size``: every slot's size [m] as solved, [S]
                (the filtered pose is shown on the geometry it was fitted with, as an unfiltered one is).
        Returns:
            the filtered poses, their joint positions and the orientations (filtered rows replaced); a lost
            track's prediction is shown as it is.
        """
        sl = self.slots
        rows = np.flatnonzero(solve[reported])
        if not len(rows):
            return dof, joints, quats
        s = reported[rows]
        fresh = sl.out_id[s] != sl.id[s]  # a new track in the slot
        restart = fresh | (sl.out_frame[s] != self.frame - 1) | np.isin(s, switched)
        level = noise[rows]
        level = np.where(np.isfinite(level), level, np.where(fresh, FILTER_NOISE, sl.out_noise[s]))
        running = (1.0 - FILTER_NOISE_RATE) * sl.out_noise[s] + FILTER_NOISE_RATE * level
        sl.out_noise[s] = np.where(fresh, level, running)
        scale = np.clip((FILTER_NOISE / np.maximum(sl.out_noise[s], 1e-9)) ** 2, 1.0, FILTER_MAX_SCALE)
        cols = self._filtered_dofs
        value, rate = sl.out_pose[s][:, cols], sl.out_rate[s][:, cols]
        self._filter.step(dof[rows][:, cols], value, rate, restart, scale)
        sl.out_pose[np.ix_(s, cols)], sl.out_rate[np.ix_(s, cols)] = value, rate
        sl.out_id[s], sl.out_frame[s] = sl.id[s], self.frame
        dof = dof.copy()
        dof[np.ix_(rows, cols)] = value
        # A restarted filter reports the fit itself, whose joints are those read back.
        rows, s = rows[~restart], s[~restart]
        if not len(rows):
            return dof, joints, quats
        joints, quats = joints.copy(), quats.copy()
        if self.launcher is not None:
            # The FK on the device, as the solve's: one upload, one launch, one readback (on an H100 the filter then
            # costs 1.09x an unfiltered update, against 1.20-1.25x with the FK in NumPy). The solved slots are the
            # active ones; the next frame uploads its own prediction before anything reads dof_pred again.
            d = self.data
            pose = np.zeros((self.capacity, dof.shape[1]), dtype=np.float32)
            pose[s] = dof[rows]
            self.transfer.put(d.inputs.dof_pred, pose)
            self.launcher.forward()
            pos, q = self.transfer.get(d.kin.joint_pos, d.kin.joint_rot)
            joints[rows], quats[s] = pos[s], q[s]
        else:  # slots shared with a batch: its launches are not this tracker's to run
            pos, rot = self.skeleton.joint_poses(dof[rows], size[s], sl.base[s])
            joints[rows], quats[s] = pos, matrix_to_quat(rot)
        return dof, joints, quats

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
        if det.rotation is not None:  # a turned camera: its rays in the tracker's camera (the image cut is done)
            px, ahead = self.camera.unrotate(px, det.rotation)
            conf = np.where(ahead, conf, 0.0)
        if det.score is not None:
            score = np.clip(np.nan_to_num(det.score, nan=0.0), 0.0, 1.0)
        else:
            score = conf.mean(1) if self.K else np.zeros(len(conf))
        vis = conf >= self.config.keypoint_threshold
        self._score_scale = self._detector_scale(score[vis.mean(1) >= WHOLE_FRACTION] if self.K else score)
        lo = np.where(vis[..., None], px, np.inf).min(1)
        hi = np.where(vis[..., None], px, -np.inf).max(1)
        extent = np.where(vis.sum(1) >= 2, np.max(hi - lo, axis=1), 0.0)
        keep = extent >= self.config.min_person_px
        src = np.nonzero(keep)[0]
        sizes = det.size[src] if det.size is not None else None
        vis_w = np.where(vis, conf, 0.0)
        app = None
        if det.appearance is not None:
            if det.appearance.shape[1] != self.slots.app.shape[1]:
                raise ValueError(f"appearance descriptors must have {self.slots.app.shape[1]} values "
                                 f"(wtrack.appearance.describe), got {det.appearance.shape[1]}")  # fmt: skip
            app = np.nan_to_num(det.appearance[src], nan=0.0)
        occluder = occluders(lo[keep], hi[keep], vis[keep].sum(1))
        return Candidates(px[keep], conf[keep], vis_w[keep], score[keep], extent[keep], src, sizes, app, occluder)

    def _segment_evidence(self, toward: np.ndarray) -> np.ndarray | None:
        """Per slot, the frames of evidence behind its segment lengths (the kernels' ``scale_w``: the scales'
        smoothness is that many frames' information), ``segment_prior_frames`` more, at most ``segment_memory``;
        ``HELD_FRAMES`` where the last fit's pose was atypical. Shifts the scales' targets in ``toward`` so that
        the table's prior, which the solve adds every frame, counts once (it is in the evidence already): with
        precision P toward target μ' and the table's π toward 0, the optimum without data is Pμ'/(P + π) = μ for
        μ' = μ(P + π)/P. None where segment lengths are not estimated so."""
        if self._segment_info is None:
            return None
        cfg, sl = self.config, self.slots
        n = np.minimum(sl.seg_frames + cfg.segment_prior_frames, cfg.segment_memory)
        n = np.where(sl.seg_typical, n, HELD_FRAMES)
        precision = n[:, None] * self._segment_info[None]
        scale = self._scale_dofs
        toward[:, scale] *= (precision + self._segment_table[None]) / precision
        return n

    def _count_segment_evidence(self, rows: np.ndarray) -> None:
        """After a solve: the fits of ``rows`` past their track's first ``SEGMENT_WARMUP_FRAMES`` whose pose the
        learned prior finds typical (energy below ``segment_pose_gate``) add a frame of evidence to their segment
        lengths; the others hold them next frame."""
        if self._segment_info is None or not len(rows):
            return
        sl = self.slots
        typical = np.ones(len(rows), dtype=bool)
        if self._segment_prior is not None:
            prior, idx = self._segment_prior
            typical = prior.energy(sl.hist1[rows][:, idx])[0] < self.config.segment_pose_gate
        typical &= sl.hist_n[rows] >= SEGMENT_WARMUP_FRAMES
        sl.seg_typical[rows] = typical
        sl.seg_frames[rows[typical]] += 1.0

    def _undo_swaps(self, frame: Frame, matches: np.ndarray, cand: Candidates) -> None:
        """Exchange the left and right keypoints of a matched track's detection where they are clearly the
        other way round from its projected prediction (:mod:`wtrack.swaps`): tracks followed last frame only
        (a lost or dormant one's prediction is stale), for at most ``SWAP_RUN`` frames in a row."""
        sl = self.slots
        if not self._side_groups or not len(matches) or frame.pred_px is None or not self.config.undo_swaps:
            sl.swap_run[:] = 0
            return
        rows = matches[(sl.time_since_update[matches[:, 0]] == 0) & (sl.hist_n[matches[:, 0]] >= 1)]
        slots, det = rows[:, 0], rows[:, 1]
        swapped = find_swaps(frame.obs[slots], frame.w[slots], frame.pred_px[slots], cand.extent[det],
                             self._side_groups, sl.out_noise[slots])  # fmt: skip
        # A run of frames that disagree with the prediction counts on whether undone or not; past SWAP_RUN the
        # detection is taken as it is until the fit has followed it (the run ends at the first frame that agrees).
        run = np.zeros_like(sl.swap_run)
        run[slots] = np.where(swapped.any(1), sl.swap_run[slots] + 1, 0)
        sl.swap_run = run
        swapped &= (run[slots] <= SWAP_RUN)[:, None]
        if swapped.any():
            obs, w = frame.obs[slots], frame.w[slots]
            apply_swaps(obs, w, swapped, self._side_groups)
            frame.obs[slots], frame.w[slots] = obs, w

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

    # ---- identity: appearance, depth order, detector scale, confirmation, pruning and merging --------------------
    def _match(self, tracks: np.ndarray, cand: Candidates, cols: np.ndarray, pred: np.ndarray,
               pred_px: list[np.ndarray], widen: float | np.ndarray) -> tuple[np.ndarray, list[int]]:  # fmt: skip
        """Associate ``tracks`` (slots) with candidates ``cols`` by Eq. 4 on the prediction (the best of the
        projected predictions ``pred_px``, each [S, K, 2]: hypotheses of where the person is), the appearance cue
        and (as an option) depth order; the gate times ``widen`` (per track). Returns (slot, candidate) matches
        [n, 2] and the candidates left unmatched (a matched candidate scoring below ``min_track_score`` counts as a
        miss, paper §4.3)."""
        cfg = self.config
        root_z = np.maximum(pred[tracks, 2], 0.1)
        track_px = self.camera.focal * self.slots.size[tracks] / root_z
        sub = _subset(cand, cols)
        # Pairs beyond the widest gate need no exact cost: they are refused either way.
        limit = cfg.gate * float(np.max(widen))
        cost = np.min([association_cost(p[tracks], track_px, sub.px, sub.conf, limit) for p in pred_px], axis=0)
        gate_cost = cost / np.broadcast_to(np.asarray(widen, dtype=float), (len(tracks),))[:, None]
        cost = self._appearance_cost(gate_cost.copy(), tracks, sub)
        cost = self._depth_order(cost, gate_cost, tracks, pred, sub)
        if np.any(np.asarray(widen) != 1.0):
            cost = self._stature_veto(cost, tracks, sub)
        # The gate bounds Eq. 4's cost alone: the appearance term ranks, it does not widen the gate.
        cost = np.where(gate_cost <= cfg.gate, cost, np.inf)
        # A track may stay unmatched at the cost of a pair at the gate with neutral appearance: two tracks whose own
        # candidates are off for a frame then do not take each other's (forced, the Hungarian method matched every
        # track it could: wtrack eval's salsa couple under correlated noise and crowd8 at heavy noise swapped ids
        # for a frame, 6 switches in 180 runs against 0 now, MPJPE within 0.2 mm).
        miss = cfg.gate + NEUTRAL_APPEARANCE * cfg.w_appearance
        pairs, unmatched, _ = associate(cost, cfg.gate + cfg.w_appearance, miss)
        pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        ok = sub.score[pairs[:, 1]] >= cfg.min_track_score * self._score_scale
        matches = np.stack([tracks[pairs[ok, 0]], cols[pairs[ok, 1]]], axis=1)
        left = sorted(set(cols[unmatched].tolist()) | set(cols[pairs[~ok, 1]].tolist()))
        return matches, left

    def _detector_scale(self, score: np.ndarray) -> float:
        """The factor on the score thresholds for this detector's score scale (``TrackerConfig.score_calibration``):
        the running median score of (mostly visible, WHOLE_FRACTION) candidates matched to confirmed tracks over
        REFERENCE_SCORE, capped at 1 (and at least MIN_SCORE_SCALE). Until 10 such scores are known, the upper
        quartile of the best mostly visible candidate's score of each of the last 30 frames stands in, once 3
        frames had one. ``score``: the frame's mostly visible candidates' scores."""
        if not self.config.score_calibration:
            return 1.0
        if len(score):
            self._frame_best.append(float(score.max()))
        if len(self._scores) >= 10:
            ref = float(np.median(self._scores))
        elif len(self._frame_best) >= 3:
            ref = float(np.percentile(self._frame_best, 75))
        else:
            return 1.0
        return float(np.clip(ref / REFERENCE_SCORE, MIN_SCORE_SCALE, 1.0))

    def _appearance_cost(self, cost: np.ndarray, slots: np.ndarray, cand: Candidates) -> np.ndarray:
        """``cost`` [T, M] of tracks ``slots`` against candidates ``cand`` with the appearance cue
        (:meth:`_with_appearance`; the veto once the track's descriptor has averaged 5 frames)."""
        if cand.appearance is None or self.config.w_appearance <= 0 or not len(slots):
            return cost
        sl = self.slots
        d = appearance_distance(sl.app[slots], cand.appearance)
        known = (sl.app_n[slots] >= 1)[:, None] & np.isfinite(d)
        return self._with_appearance(cost, d, known, (sl.app_n[slots] >= 5)[:, None])

    def _with_appearance(self, cost: np.ndarray, d: np.ndarray, known: np.ndarray, mature: np.ndarray) -> np.ndarray:
        """``cost`` plus w_appearance × the descriptor distance ``d`` where ``known`` (elsewhere
        ``NEUTRAL_APPEARANCE``); infinite where ``known``, ``mature`` (the descriptor has averaged enough frames to be
        trusted) and ``d`` is above the veto."""
        cfg = self.config
        out = cost + cfg.w_appearance * np.where(known, d, NEUTRAL_APPEARANCE)
        return np.where(known & mature & (d > cfg.appearance_veto), np.inf, out)

    def _expected(self, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where lost tracks' people would be now [m] (camera frame), [n, 3] each: had they walked on as when last
        seen, or had they stopped there."""
        sl = self.slots
        unseen = sl.time_since_update[slots].astype(float)[:, None]
        return sl.loss_root[slots] + sl.loss_vel[slots] * unseen, sl.loss_root[slots]

    def _floor_distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Distance [m] between camera-frame points ``a`` and ``b`` (broadcast, [..., 3]) on the floor, or in the
        camera's horizontal plane (x, z) without one."""
        cam = self.camera
        if cam.has_extrinsics:
            return np.linalg.norm(cam.cam_to_world(a)[..., :2] - cam.cam_to_world(b)[..., :2], axis=-1)
        return np.linalg.norm((a - b)[..., [0, 2]], axis=-1)

    def _reid_gate(self, slots: np.ndarray) -> np.ndarray:
        """Re-identification gates [m] of lost tracks: ``reid_distance``, widening by 2 cm per unseen frame, ≤ 3 m."""
        return np.minimum(self.config.reid_distance + 0.02 * self.slots.time_since_update[slots], 3.0)

    def _depth_order(self, cost: np.ndarray, gate_cost: np.ndarray, live: np.ndarray, pred: np.ndarray,
                     cand: Candidates) -> np.ndarray:  # fmt: skip
        """An occluded candidate is not matched to a track predicted 0.3 m or more in front of the track that best
        matches its occluder: a person hidden by another stays behind them (``TrackerConfig.depth_order``).

        Only clear cases count — the candidate shows at most 60% of the keypoints and its occluder a quarter of
        them more — because visible counts also fall by noise: on wtrack eval at heavy noise the looser test of
        :func:`occluders` alone swapped tracks of people walking past each other (enter6: 8 switches against 0)."""
        if not self.config.depth_order or cand.occluder is None or len(live) < 2:
            return cost
        shown = (cand.vis_w > 0).sum(1)
        occ = cand.occluder
        clear = (occ >= 0) & (shown <= 0.6 * self.K)
        clear &= np.where(occ >= 0, shown[np.maximum(occ, 0)] >= shown + 0.25 * self.K, False)
        occluded = np.nonzero(clear)[0]
        if not len(occluded):
            return cost
        cost = cost.copy()
        z = pred[live, 2]
        for m in occluded:
            n = cand.occluder[m]
            u = int(np.argmin(gate_cost[:, n]))
            if gate_cost[u, n] > self.config.gate:
                continue
            front = z < z[u] - 0.3
            front[u] = True  # nor to the occluder's own track
            cost[front, m] = np.inf
        return cost

    def _stature_veto(self, cost: np.ndarray, tracks: np.ndarray, cand: Candidates) -> np.ndarray:
        """Under a floor: infinite cost where a candidate's ground-plane stature differs from the track's size by
        more than ``reid_size_ratio`` (someone else), as for re-identification."""
        if not self.camera.has_extrinsics:
            return cost
        skel, sl = self.skeleton, self.slots
        stature = size_from_ground(self.camera, cand.px, cand.vis_w, self.roles, skel.size_default,
                                   (skel.size_min, skel.size_max))  # fmt: skip
        differs = np.abs(stature[None] / sl.size[tracks][:, None] - 1) > self.config.reid_size_ratio
        return np.where(differs & np.isfinite(stature)[None], np.inf, cost)

    def _prune(self, lost: np.ndarray) -> None:
        """Delete tracks unlikely to be a person: one matched in fewer than ``min_reid_hits`` frames when it turns
        dormant, and a young one (10-29 frames) matched in fewer than ``min_hit_ratio`` of its frames."""
        cfg, sl = self.config, self.slots
        live = (sl.id >= 0) & ~sl.tentative
        dormant_now = lost & (sl.time_since_update == cfg.max_age + 1) & (sl.hits < cfg.min_reid_hits)
        young = live & (sl.age >= 10) & (sl.age < 30) & (sl.hits < cfg.min_hit_ratio * sl.age)
        sl.id[live & (dormant_now | young)] = -1

    def _update_appearance(self, cand: Candidates, det_of_slot: np.ndarray, solve: np.ndarray) -> None:
        """Each matched track's descriptor moves toward its candidate's (a running mean, then at a rate of 0.1 per
        frame), part by part where the candidate shows the part; skipped for candidates occluding or occluded by
        another (their regions hold two people's colours)."""
        if cand.appearance is None:
            return
        sl = self.slots
        s = np.nonzero(solve & (sl.id >= 0) & (det_of_slot >= 0))[0]
        s = s[~self._occlusion_involved(cand)[det_of_slot[s]]]
        if not len(s):
            return
        new = cand.appearance[det_of_slot[s]].reshape(-1, PARTS, PART_BINS)
        old = sl.app[s].reshape(-1, PARTS, PART_BINS)
        shown, had = new.sum(-1) > 0, old.sum(-1) > 0
        rate = np.maximum(1.0 / (sl.app_n[s] + 1), 0.1)[:, None, None]
        mixed = np.where(had[..., None], (1 - rate) * old + rate * new, new)
        sl.app[s] = np.where(shown[..., None], mixed, old).reshape(len(s), -1)
        sl.app_n[s] += shown.any(-1)

    @staticmethod
    def _occlusion_involved(cand: Candidates) -> np.ndarray:
        """Candidates occluding or occluded by another, [M] bool."""
        involved = np.zeros(len(cand), dtype=bool)
        occ = cand.occluder
        if occ is not None:
            involved[occ >= 0] = True
            involved[occ[occ >= 0]] = True
        return involved

    def _confirm(self, solve: np.ndarray) -> np.ndarray:
        """Confirm tentative tracks matched in ``confirm_frames`` frames: each takes the id of the lost or dormant
        track it continues — by where that person would be (walked on or stopped), stature and appearance — or a
        new id. Returns the slots confirmed under a new id, [S] bool."""
        cfg, sl = self.config, self.slots
        confirmed = np.zeros(self.capacity, dtype=bool)
        ready = np.nonzero((sl.id >= 0) & sl.tentative & solve & (sl.hits >= cfg.confirm_frames))[0]
        if not len(ready):
            return confirmed
        old = np.nonzero((sl.id >= 0) & ~sl.tentative & ~solve)[0]
        pairs = []
        if len(old):
            root = sl.hist1[ready, 0:3]
            cam = self.camera
            # Depth along the ray is proportional to the assumed size: the old track's positions are compared as if
            # it had the new track's size, so that a stature misjudged on either side does not move it away.
            rescale = (sl.size[ready][:, None] / np.maximum(sl.size[old], 1e-6)[None])[..., None]  # [R, O, 1]
            distance = np.min([self._floor_distance(root[:, None], e[None] * rescale) for e in self._expected(old)],
                              axis=0)  # fmt: skip
            cost = distance / self._reid_gate(old)[None]
            if cam.has_extrinsics and self.calibration is None:
                # Statures differ: someone else. Under a self-calibrated floor statures are too uncertain to veto
                # (the street video: 1.14 against 1.54 m for one woman before and after she was hidden).
                ratio = sl.size[ready][:, None] / sl.size[old][None]
                cost = np.where(np.abs(ratio - 1) > cfg.reid_size_ratio, np.inf, cost)
            if cfg.w_appearance > 0:
                d = appearance_distance(sl.app[ready], sl.app[old])
                known = (sl.app_n[ready] >= 1)[:, None] & (sl.app_n[old] >= 1)[None] & np.isfinite(d)
                cost = self._with_appearance(cost, d, known, (sl.app_n[old] >= 5)[None])
            pairs, _, _ = associate(cost, 1.0 + cfg.w_appearance)
        taken = set()
        for r, o in pairs:
            s, t = int(ready[r]), int(old[o])
            sl.id[s] = sl.id[t]
            sl.age[s], sl.hits[s] = sl.age[t], sl.hits[t] + sl.hits[s]
            if sl.app_n[t] > 0:
                sl.app[s], sl.app_n[s] = sl.app[t], sl.app_n[t]
            sl.id[t] = -1
            taken.add(s)
        known = self._known_heights
        for s in ready:
            sl.tentative[s] = False
            if s in taken:
                continue
            sl.id[s] = self._ids_issued
            self._ids_issued += 1
            confirmed[s] = True
            if int(sl.id[s]) in known:  # a stature the user gave for this id (see _keep_known_heights)
                sl.fixed_size[s] = True
                self._set_size(int(s), known[int(sl.id[s])])
        return confirmed

    def _merge(self, kp: np.ndarray, w: np.ndarray, solve: np.ndarray) -> None:
        """Two confirmed tracks whose fitted keypoints [px] coincide (Eq. 4 cost below ``merge_cost``, over the
        keypoints both observe) for ``merge_frames`` frames explain one person: the one matched in fewer frames is
        deleted."""
        cfg, sl = self.config, self.slots
        if cfg.merge_cost <= 0:
            return
        s = np.nonzero(solve & (sl.id >= 0) & ~sl.tentative)[0]
        sl.overlap[(sl.id < 0) | ~solve] = 0
        if len(s) < 2:
            return
        size_px = np.maximum(self.camera.focal * sl.size[s] / np.maximum(sl.hist1[s, 2], 0.1), 1.0)
        # Only pairs whose boxes (of their weighted keypoints) lie within merge_cost of each other can coincide: a
        # keypoint both observe lies in both boxes, so its distance is at least the boxes' gap.
        seen = w[s] > 0
        lo = np.where(seen[..., None], kp[s], np.inf).min(1)
        hi = np.where(seen[..., None], kp[s], -np.inf).max(1)
        gap = np.maximum(np.maximum(lo[:, None] - hi[None], lo[None] - hi[:, None]), 0.0).max(-1)  # [n, n]
        cost = np.full((len(s), len(s)), np.inf)
        i, j = np.nonzero(gap / size_px[:, None] < cfg.merge_cost)
        keep = i != j
        i, j = i[keep], j[keep]
        if len(i):
            cost[i, j] = overlap_cost(kp[s], w[s], size_px, i, j)
        close = (cost < cfg.merge_cost).any(1)
        sl.overlap[s] = np.where(close, sl.overlap[s] + 1, 0)
        for i in np.nonzero(close & (sl.overlap[s] >= cfg.merge_frames))[0]:
            j = int(np.argmin(cost[i]))
            a, b = int(s[i]), int(s[j])
            if sl.id[a] < 0 or sl.id[b] < 0:
                continue
            loser = a if (sl.hits[a], -sl.id[a]) < (sl.hits[b], -sl.id[b]) else b
            sl.id[loser] = -1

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
        turn = Rotation.from_quat(np.append(self.camera.up_cam, 0.0))  # 180° about up (camera frame)
        for (s, c), h in zip(((s, c) for s, c in new for _ in self._hyp_poses), free, strict=False):
            pose, turned = self._hyp_poses[len(rows) % len(self._hyp_poses)]
            self._copy_geometry(h, s)
            if turned:
                sl.base[h] = (turn * Rotation.from_quat(sl.base[s])).as_quat()
            sl.hist1[h] = np.where(np.arange(len(pose)) < 3, sl.hist1[s], pose)
            rows.append((s, h, c))
        self._geometry_dirty = True
        return np.array(rows, dtype=np.int64).reshape(-1, 3)

    def _recovery(self, matches: np.ndarray, pred: np.ndarray, taken: int) -> np.ndarray:
        """Spare slots that solve each locked track (matched this frame) again from its prediction with σ annealed as
        for a new track: rows (track slot, spare slot, candidate), [n, 3]. ``taken``: spare slots the new tracks'
        hypotheses already hold (the first ones of ``free()``).

        The Welsch fit term stops pulling a keypoint a few σ away, so a limb fitted in the wrong depth (a sitting
        person's thigh turned down and back while the knee is seen in front) stays there however clearly the
        keypoints say otherwise; a wide σ reaches them again. ``finish`` keeps the recovered fit only where it is
        clearly better (HYPOTHESIS_MARGIN) with the priors and the smoothness to the same prediction counted.
        """
        cfg, sl = self.config, self.slots
        if not cfg.recover_locked or not len(matches):
            return np.zeros((0, 3), dtype=np.int64)
        rows = matches[(sl.locked[matches[:, 0]] >= LOCK_FRAMES) & ~sl.tentative[matches[:, 0]]]
        if not len(rows):
            return np.zeros((0, 3), dtype=np.int64)
        h = self._spare_slots(rows[:, 0], taken)
        rows = rows[: len(h)]
        s = rows[:, 0]
        sl.hist1[h] = pred[s]  # the start (plan measures its smoothness against pred[s] itself)
        if self._recovery_start is not None:
            pose, dofs = self._recovery_start
            sl.hist1[np.ix_(h, dofs)] = pose[dofs]
        return np.stack([s, h, rows[:, 1]], axis=1).astype(np.int64)

    def _limb_checks(self, matches: np.ndarray, pred: np.ndarray, taken: int) -> tuple[np.ndarray, np.ndarray]:
        """Spare slots that solve one confirmed track (matched this frame) from its prediction with one limb mirrored
        in depth (:mod:`wtrack.limbs`: the upper segment, the lower, both): rows (track slot, spare slot, candidate)
        [n, 3], and the track's previous pose mirrored alike [n, D].

        A limb the local solve fitted with the wrong sign in depth stays there (both signs project alike). The
        mirrored start's motion term pulls toward the prediction mirrored alike, so fit, priors and smoothness weigh
        the two histories evenly; ``finish`` keeps the mirror where it is clearly better (LIMB_MARGIN). One
        (track, limb) pair a frame at most, in turn, each about every ``limb_checks`` frames where there are fewer
        pairs than that: the cost stays three solves a frame however many people are tracked."""
        cfg, sl = self.config, self.slots
        none = np.zeros((0, 3), dtype=np.int64), np.zeros((0, self.skeleton.dof_count))
        self._limb_checked = None
        if cfg.limb_checks <= 0 or not len(matches) or not self._limbs:
            return none
        rows = matches[~sl.tentative[matches[:, 0]] & (sl.hist_n[matches[:, 0]] >= 2)]
        pairs = len(rows) * len(self._limbs)
        if not pairs or self.frame % max(1, cfg.limb_checks // pairs):
            return none
        self._limb_turn = (self._limb_turn + 1) % pairs
        row, limb = rows[self._limb_turn // len(self._limbs)], self._limb_turn % len(self._limbs)
        s = row[:1]
        both, deep = mirrored_limbs(self.skeleton, np.concatenate([pred[s], sl.hist1[s]]), np.tile(sl.size[s], 2),
                                    np.tile(sl.base[s], (2, 1)), self._limbs[limb : limb + 1])  # fmt: skip
        v = np.flatnonzero(deep[0])
        h = self._spare_slots(np.full(len(v), s[0]), taken)
        v = v[: len(h)]
        if not len(v):
            return none
        sl.hist1[h] = both[0, v]
        self._limb_checked = (int(s[0]), int(limb))
        return np.stack([np.full(len(v), s[0]), h, np.full(len(v), row[1])], axis=1).astype(np.int64), both[1, v]

    def _spare_slots(self, src: np.ndarray, taken: int) -> np.ndarray:
        """Free slots (after the first ``taken``, which earlier hypotheses hold) to solve tracks ``src`` [n] again
        from another start, growing the slots where they are short (a batch's fixed slots may give fewer than n):
        each given its track's geometry, motion-history count and segment evidence. Returns them, [≤ n]."""
        sl = self.slots
        free = sl.free()[taken:]  # matched slots are never free
        if len(free) < len(src) and not self._shared:
            self._grow(self.capacity + len(src) - len(free))
            free = sl.free()[taken:]
        h = free[: len(src)]
        s = src[: len(h)]
        self._copy_geometry(h, s)
        sl.hist_n[h] = sl.hist_n[s]
        sl.seg_frames[h], sl.seg_typical[h] = sl.seg_frames[s], sl.seg_typical[s]
        return h

    def _copy_geometry(self, dst, src) -> None:
        """Give spare slots ``dst`` the person geometry (size, rest pose, bone and keypoint offsets, foot heights) of
        slots ``src`` (ints or index arrays), to solve the same person from another start."""
        sl = self.slots
        for name in ("size", "base", "bone", "kpoff", "kp_floor"):
            getattr(sl, name)[dst] = getattr(sl, name)[src]
        self._geometry_dirty = True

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
        prior = cfg.mean_size(skel)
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
        tentative = cfg.confirm_frames > 1
        for i, m in enumerate(idx):
            s = int(free[i])
            if tentative:  # an internal key until confirmed (see _confirm)
                sl.id[s] = TENTATIVE_KEY + self._keys_issued
                self._keys_issued += 1
            else:
                sl.id[s] = self._ids_issued
                self._ids_issued += 1
            sl.tentative[s] = tentative
            sl.age[s] = sl.time_since_update[s] = sl.hist_n[s] = sl.size_from[s] = 0
            sl.seg_frames[s], sl.seg_typical[s] = 0.0, True
            sl.hits[s] = sl.overlap[s] = sl.app_n[s] = sl.locked[s] = 0
            if int(sl.id[s]) in known:  # a stature the user gave for this id: kept (see _keep_known_heights)
                size[i], fixed[i] = known[int(sl.id[s])], True
            sl.fixed_size[s] = fixed[i]
            sl.size_samples[s] = np.nan
            # Where the ground-plane size could not be read (a person entering through the image's edge, feet or
            # head outside), the population's mean the track starts from counts as its first sample: one vote in
            # the median (without it, the street video's tall people, sized from the ground plane alone, came
            # out 2.46-2.69 m instead of 2.33-2.54 and fewer feet met the floor: 77% → 72%).
            sl.size_count[s] = 0 if fixed[i] or not np.isfinite(size[i]) else 1
            if sl.size_count[s]:
                sl.size_samples[s, 0] = size[i]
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
        return idx[(cand.score[idx] >= self.config.alpha * self._score_scale) & visible[0] & visible[1] & visible[2]]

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
        distance = np.min([self._floor_distance(roots, e[:, None]) for e in self._expected(dormant)], axis=0)
        cost = distance / self._reid_gate(dormant)[:, None]
        sub = _subset(cand, idx)
        cost = self._stature_veto(cost, dormant, sub)
        cost = self._appearance_cost(cost, dormant, sub)
        pairs, _, _ = associate(cost, 1.0 + cfg.w_appearance)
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

    def _refine_sizes(self, cand: Candidates, matches: np.ndarray, joints: np.ndarray) -> None:
        """Median of the ground-plane size over the frames in which the track's fit stands upright (``size_upright``),
        else over its first ``size_frames`` frames (paper §4.1, made robust); the spawn's estimate is the first
        sample either way."""
        cfg, sl = self.config, self.slots
        if not (cfg.adapt_size and self.camera.has_extrinsics and len(matches)):
            return
        m = matches[:, 0]
        # Tried and measured worse on wtrack eval: skipping samples of candidates that occlude or are occluded by
        # another (four scenes at realistic noise: 74.2 → 76.2 mm), and sampling beyond size_frames until that many
        # samples (a dancer whose first 30 frames gave none was then sized 0.97 m from three odd poses); sampling
        # every frame of the track (heights 43 → 65 mm at low noise: crouches, kicks and jumps as samples); zeroing
        # the segment scales when the size moved by > 5% from the one they were fitted under (realistic noise
        # MPJPE 81 → 85 mm: the scales carry the person's proportions, not only the size's error).
        # With size_upright, every sample after the spawn's comes from an upright fit, the first frames' too: a person
        # sitting down within them was sized from the sitting frames (wtrack eval's squat scene, heavy noise: 1.05 m
        # for 1.62). Measured on wtrack eval: MPJPE 64 / 71 / 89 → 62 / 72 / 86 mm at low / realistic / heavy
        # noise, heights 35 / 32 / 46 → 39 / 31 / 36 mm, root 132 / 111 / 156 → 119 / 110 / 143 mm. Withdrawing the
        # spawn's own sample when the first fit is not upright changed nothing.
        if cfg.size_upright:
            # A track's second sample is taken whatever the fit's pose, as the spawn's first is: a track started at
            # the prior size cannot be fitted upright when the person is much shorter (the fit bends to the image),
            # so waiting for an upright fit waited for good (wtrack eval's walk at low noise: a 1.52 m walker
            # entering through the image's edge kept 1.70 m, heights 52 mm off, root 175 mm).
            keep = self._upright(joints[m], sl.size[m]) | (sl.size_count[m] < 2)
        else:
            keep = sl.age[m] - sl.size_from[m] < cfg.size_frames
        keep &= ~sl.fixed_size[m]
        slots, m_idx = matches[keep, 0], matches[keep, 1]
        if len(slots) == 0:
            return
        skel = self.skeleton
        est = size_from_ground(self.camera, cand.px[m_idx], cand.vis_w[m_idx], self.roles, skel.size_default,
                               (skel.size_min, skel.size_max))  # fmt: skip
        ok = np.isfinite(est)
        slots, est = slots[ok], est[ok]
        if len(slots) == 0:
            return
        # The first size_frames samples stay where they are; later ones overwrite the oldest of the ring after them.
        first = min(cfg.size_frames, MAX_SIZE_SAMPLES - 1)
        count = sl.size_count[slots]
        at = np.where(count < MAX_SIZE_SAMPLES, count, first + (count - first) % (MAX_SIZE_SAMPLES - first))
        sl.size_samples[slots, at] = est
        sl.size_count[slots] = count = count + 1
        n = np.minimum(count, MAX_SIZE_SAMPLES)
        # After the first frames the median moves slowly: it is taken every fifth sample (its cost, per person).
        due = (n <= cfg.size_frames) | (n % 5 == 0)
        rows = slots[due]
        if len(rows) == 0:
            return
        # The median of each row's samples (NaN where none: sorted last), without nanmedian's per-row overhead.
        ordered = np.sort(sl.size_samples[rows], axis=1)
        k, i = n[due], np.arange(len(rows))
        med = 0.5 * (ordered[i, (k - 1) // 2] + ordered[i, k // 2])
        for s, v in zip(rows, med, strict=True):
            if abs(v - sl.size[s]) > 0.003 * sl.size[s]:
                self._set_size(int(s), float(v))

    def _upright(self, joints: np.ndarray, size: np.ndarray) -> np.ndarray:
        """Per fitted person (joints [N, J, 3] camera frame, size [N] m): its top joint stands at least
        ``UPRIGHT_FRACTION`` of its rest height above its lowest joint (standing or walking, not crouching, kicking
        or lying), so that a ground-plane size estimate holds."""
        top, extent = self._upright_extent
        h = joints @ self.camera.up_cam
        return h[:, top] - h.min(1) >= UPRIGHT_FRACTION * extent * size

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
        sl.size_samples[redo] = np.nan
        sl.size_count[redo] = 0
