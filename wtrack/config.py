"""Tracker configuration: the defaults, and the paper's settings as a preset."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import Enum


class Solver(str, Enum):
    """Per-frame solver of Eq. 1: Levenberg–Marquardt/IRLS, or the paper's (preconditioned) gradient ascent."""

    LM = "lm"
    GRADIENT = "gradient"


@dataclass
class TrackerConfig:
    """Settings of :class:`wtrack.Tracker`. Angles in radians, lengths in metres, unless named otherwise."""

    solver: Solver | str = Solver.LM
    """Per-frame solver (``"lm"`` or ``"gradient"``)."""
    iterations: int = 10
    """Solver iterations per frame, for all persons at once (the most any person runs)."""
    settled_iterations: int = 7
    """LM iterations for a settled track (at most ``iterations``): one fitted in the last frame, at least
    ``SETTLED_AGE`` frames old, and not compared with a hypothesis this frame. Its warm start is its own
    prediction; new, reacquired and recovering tracks and their hypotheses keep ``iterations``, as everyone does
    with 0 (the paper preset: gradient ascent needs its 100). On wtrack eval (15 scenes, four noise levels, three
    draws) 7 against 10 changes MPJPE by -1.4 to +0.8 mm, and takes 0.84× the CPU ``update()`` time at 32 persons."""
    w_limit: float = 1.0
    """Weight w_L of the joint-limit term E_L (paper: 0.1)."""
    w_smooth: float | None = None
    """Weight w_A of the smoothness term E_A against the constant-velocity prediction (paper: 0.05); None takes
    the skeleton file's suggestion (human: 0.5; 1.0 cuts the acceleration error 47 → 42 mm/frame² on wtrack eval
    but raises the root error 123 → 147 mm), else 0.5."""
    w_pose: float | None = None
    """Weight w_P of a pull of every joint angle (and the root's tilt) toward the rest pose (not in the paper: 0
    there). It keeps weakly observed angles (depth-ambiguous bends, twists) from drifting under detector noise and
    from absorbing bone-length mismatch as depth tilt. None takes the skeleton file's suggestion (human: 1.0; the
    hand and robot-arm examples: 0.1), else 1.0."""
    pose_prior: str | None = None
    """Learned pose prior (a Gaussian mixture over joint angles, :mod:`wtrack.prior`): a prior file, ``"none"`` for
    the pull toward the rest pose alone, or None for the one the skeleton file names (human: trained on CMU)."""
    w_prior: float = 0.01
    """Weight of the learned prior's energy (its negative log-likelihood ×2) against the fit term."""
    pose_hypotheses: bool = True
    """Solve each new track also from a deeply bent start in a spare slot of the same launch and keep the better
    fit (a crouching or sitting person seen from the front is otherwise fitted with the thighs mirrored in depth)."""
    recover_locked: bool = True
    """Where a confirmed track's fit has left confident keypoints far outside the robust fit term for
    ``LOCK_FRAMES`` frames (a limb stuck in the wrong depth, which the Welsch term then no longer pulls), solve it
    again from its prediction with σ annealed in a spare slot of the same launch and keep the better fit (fit,
    priors and smoothness alike)."""
    limb_checks: int = 0
    """Every this many frames (about), each confirmed track's arms and legs are solved again in spare slots from the
    prediction with the limb mirrored in depth (its upper segment, its lower, both; the motion term toward the
    prediction mirrored alike), one (track, limb) pair a frame in turn (less often where there are more pairs: the
    cost stays three solves a frame), and a mirror that explains the frame better in two checks of the pair in a row
    is taken: a local solve never crosses from one depth sign of a limb to the other. 0 (the default) turns it off:
    on wtrack eval (three noise draws, 15 scenes) 10 gives MPJPE 60.5 / 69.8 / 82.0 → 60.8 / 68.8 / 81.5 mm at low /
    realistic / heavy noise (occlude 94 → 88, salsa 78 → 75 at realistic; salsa 63 → 66 at low), for about 3 ms a
    frame more on the CPU; the offline refinement's choice over all frames (``OfflineSettings.limb_flips``) gains
    more. (Taking a mirror on one check's win gave 59.7 / 69.8 / 83.1: a squatting person's thighs taken mirrored.)"""
    adapt_segments: bool = True
    """Refine each person's segment lengths (torso, limbs, shoulder and hip width) within the skeleton's bounds over
    time (not in the paper: its preset keeps the table lengths). Real people and mocap rigs depart from the table
    means by 5–15% per segment, and a monocular fit otherwise absorbs the mismatch by tilting limbs in depth."""
    scale_prior_sd: float = 1.0
    """Standard deviation of the prior pulling segment scales to the table (fraction of the table length; each
    scale stays within its skeleton's range whatever the prior). On wtrack eval (three noise draws, 15 scenes) 0.6 →
    1.0 gives MPJPE 57.8 / 66.2 / 77.8 → 56.9 / 64.1 / 77.3 mm online and 50.2 / 53.4 / 63.3 → 49.2 / 51.5 / 63.5
    offline at low / realistic / heavy noise: the rigs' proportions (shoulders 0.65 of the table's width) are far
    from the table, and the per-track estimate over the frames (``segment_memory``) already weighs the table as
    ``segment_prior_frames`` frames of evidence."""
    smooth_scale_step: float = 0.01
    """Per-frame change of a segment scale that costs as much smoothness as one radian (scales settle slowly). At
    0.003 a track's scales were fixed by its first few fits (a walker entering through the image's edge kept a
    shank 14% short) and barely moved after; on wtrack eval 0.003 / 0.01 / 0.03 give MPJPE 65 / 64 / 64 (low noise),
    73 / 72 / 75 mm (realistic; root error 111 / 111 / 135) and 90 / 89 / – (heavy), heights 40 / 35 / 31 mm
    (low) and 48 / 46 / – (heavy). Used where ``segment_memory`` is 0."""
    segment_memory: int = 300
    """At most this many frames of evidence in a track's estimate of its segment lengths (0: the fixed smoothness of
    ``smooth_scale_step`` instead). Each fit refines the lengths as a recursive least-squares (Kalman) update: the
    smoothness toward the estimate so far weighs as much as the information of the frames it rests on
    (:func:`wtrack.model.segment_information` per frame, ``segment_prior_frames`` more, at most this many), so a
    track's first frames count fully and later ones less — where the fixed smoothness kept a track's first fit for
    good (a 0.20 m shoulder width fitted as the table's 0.33 m, turned in depth). A track's first 15 fits hold the
    lengths (they are its least settled). The cap lets an estimate follow a person seen better later."""
    width_evidence: float = 0.2
    """The fraction of a frame's information about a segment length that counts as evidence for the widths (the
    skeleton's scale groups marked ``width``: the human's shoulders and hips). A width trades against a turn of the
    body in depth, so the fit reaches the same trade-off frame after frame and its frames are not independent
    evidence; counted fully they fixed a track's first, turned-in-depth guess (a 0.20 m shoulder width fitted 0.30 m
    apart, the arms then spread in depth). On wtrack eval (realistic noise, 15 scenes × 3 draws) 1 / 0.2 / 0.05
    give MPJPE 63.5 / 62.0 / 62.9 mm online and 50.8 / 50.1 / 51.2 offline; 0.2 for the shoulders alone or for the
    head and feet too changes that by ≤ 0.2 mm. A person seen only side-on shows no width at all: theirs stays the
    table's."""
    undo_swaps: bool = True
    """Undo a detection's left/right limb swaps (arms, legs, face) against the track's projected prediction before
    the fit (:mod:`wtrack.swaps`); a swap that persists for more than ``SWAP_RUN`` frames is taken. On wtrack eval
    (15 scenes × 3 draws) online MPJPE 55.4 / 64.2 / 77.2 / 70.1 → 54.8 / 63.5 / 77.4 / 68.6 mm at low /
    realistic / heavy / correlated noise, acceleration error 0.4-0.7 mm/frame² lower at every level; with the
    noise model's swaps drawn without changing its other draws, undoing them gave what no swaps give (four
    scenes × four draws: 62.2 against 62.5 mm; 65.2 with the swaps taken)."""
    segment_prior_frames: float = 10.0
    """The anthropometric table's weight in a track's estimate of its segment lengths, in frames of evidence."""
    stature_prior: float = 10.0
    """Weight of a prior holding the segment scales' change of the stature at zero (per unit of that relative change,
    squared; folded into the learned prior, so none without one; only with ``segment_memory``): the stature is
    the size's — from the ground plane, the caller or the population — which one camera cannot check against the
    limbs. Fitted freely, the scales grew it by 2-5% and the person was placed that much further away."""
    segment_pose_gate: float = 60.0
    """Only fits whose pose the learned prior finds typical (its energy, −2 log-likelihood up to a constant, below
    this; standing and walking poses score 20-40) refine the segment lengths; in other poses (a squat, a kick,
    a dance figure) the lengths are held, as there the scales would absorb what the prior resists in the pose.
    Without a learned prior every fit counts."""
    velocity_damping: float = 0.8
    """Fraction of the last frame's velocity carried into the prediction θ̂ (1 = the paper's constant velocity).
    Chosen on wtrack eval's nine scenes: 0.8 gives 98.6 mm MPJPE against 101.7 at 1.0 (0.65: 97.9) with the same
    acceleration error; the undamped prediction overshoots and lets standing people drift along the viewing ray."""
    smooth_translation_scale: float = 0.1
    """Root motion [m] that costs as much smoothness as one radian of joint motion."""
    output_filter: bool = True
    """Filter each reported pose with a One-Euro filter (:mod:`wtrack.smoothing`; not in the paper): causal, adaptive
    (a still joint is smoothed, a moving one follows), on the output only — the tracker's own state stays the fit."""
    filter_cutoff: float = 1.0
    """The output filter's cutoff [Hz] for a still pose parameter."""
    filter_beta: float = 1.0
    """The output filter's cutoff increase [Hz] per rad/s of a joint angle's speed (segment scales: per unit/s)."""
    fps: float = 30.0
    """Frame rate of the input [Hz] (the output filter's time base); ``wtrack track`` and ``wtrack batch`` set the
    input's."""
    sigma_fraction: float = 0.1
    """σ of the Gaussian fit term (Eq. 5) as a fraction of the person's projected size in pixels."""
    sigma_anneal_new: float = 10.0
    """On a track's first frame σ starts this many times wider and narrows over the first half of iterations."""
    alpha: float = 0.5
    """Spawn threshold on a candidate's score (paper: α = 0.5)."""
    keypoint_threshold: float = 0.2
    """A keypoint counts as visible (for spawning and sizing) at or above this confidence."""
    max_age: int = 5
    """Frames a track stays reported (status lost, extrapolated) while unmatched (paper: 0, delete at once)."""
    reid_frames: int = 150
    """Frames a track that has been unmatched for longer than ``max_age`` stays dormant — neither reported nor
    exported, predicted in 3D — so that a person who reappears after an occlusion or after leaving the view gets
    their id back (paper: 0). The default is 5 s at 30 fps (wtrack eval's leave scene: a walker out of view for
    3.5 s)."""
    dormant_match_frames: int = 60
    """For this many frames after turning dormant, a track is also associated (after the reported tracks, with a
    widening gate) with the candidates left, including partial ones that cannot start or re-identify a track — a
    person seen only in part behind an occluder (0: dormant tracks come back only by re-identification)."""
    reid_distance: float = 1.0
    """Re-identification gate [m]: how far on the floor a reappearing person may be from where the dormant track
    would be had it walked on (or stopped) since last seen; it widens by 2 cm per unseen frame, up to 3 m."""
    reid_size_ratio: float = 0.1
    """Re-identification gate on stature (camera with a floor): sizes may differ by this fraction."""
    min_track_score: float = 0.2
    """A matched candidate scoring below this counts as a miss (the paper's "very low score")."""
    score_calibration: bool = True
    """Read ``alpha`` and ``min_track_score`` on the detector's own score scale: where the running median score of
    the candidates matched to confirmed tracks is below 0.6, both are scaled by median / 0.6 (at least 0.2), so a
    detector whose scores run low (a small model, hard footage: keypoint confidences of 0.4) still spawns people
    (not in the paper: absolute thresholds there). Only candidates showing 70% of their keypoints count; until 10
    matched scores are known, the upper quartile of each frame's best such candidate (from 3 frames on) stands in.
    The keypoint threshold is not scaled (scaling it cost 4 mm MPJPE at realistic noise)."""
    confirm_frames: int = 3
    """A new track is tentative — not reported, no id — until matched in this many consecutive frames; unmatched
    once before that, it is dropped (1 = confirmed at once, as in the paper). At confirmation it is compared with
    the lost and dormant tracks and takes the id of the one it continues (re-identification), else a new id."""
    min_reid_hits: int = 10
    """A track matched in fewer frames than this is deleted, not kept dormant, when it loses its detections (a
    short-lived track is more likely a ghost than a person worth waiting for)."""
    min_hit_ratio: float = 0.5
    """A track younger than 30 frames (and at least 10) that was matched in fewer than this fraction of its frames
    is deleted: it mostly extrapolates (a ghost between two people, a flickering false detection)."""
    merge_cost: float = 0.04
    """Two confirmed tracks whose fitted keypoints stay within this Eq. 4 cost of each other (4% of the person's
    projected size) for ``merge_frames`` frames explain one person: the one matched in fewer frames is deleted. At
    0.1 over 3 frames it deleted one of the salsa couple on wtrack eval (heavy noise)."""
    merge_frames: int = 5
    """Consecutive frames two tracks must overlap before they are merged."""
    w_appearance: float = 0.5
    """Weight of the appearance cue in association (added to Eq. 4's cost, which the gate still bounds) where the
    detections carry appearance descriptors (video input: colour histograms of torso and legs)."""
    appearance_veto: float = 0.55
    """Appearance distance (Hellinger, 0 = alike, 1 = disjoint) above which a track and a candidate are not
    associated and a dormant track is not re-identified, once the track's descriptor has seen 5 frames."""
    depth_order: bool = False
    """An occluded candidate (keypoints missing inside a nearer candidate's box) is not matched to a track predicted
    in front of the track that matched the occluder: a person hidden by another stays behind them. Off by default:
    on wtrack eval it changed nothing at realistic noise and added switches at heavy noise (docs/BENCHMARKS.md)."""
    gate: float = 0.5
    """Association gate on Eq. 4's cost, in units of the person's projected size."""
    adapt_size: bool = True
    """Personalise each skeleton to the person's size (paper §4.1); False uses the skeleton's default size."""
    localize_root: bool = True
    """Place each new skeleton by Eq. 2–3 (paper §4.2); False starts from the zero pose, as the paper's ablation."""
    size: float | None = None
    """Size [m] (height) of every person when the caller knows it; per-candidate sizes in Detections win."""
    population_height: float | None = None
    """Mean stature [m] of the people this camera sees (children, a team), which fixes the scale a self-calibrated
    floor cannot see and the size of a person before the floor is known; None: the skeleton's default size (human:
    1.70 m), or ``size`` where that is given."""
    heights: str | None = None
    """Known statures [m] of particular track ids, ``"ID:M,ID:M"`` (ids from an earlier run of the same input): such
    a track's skeleton is sized so that its exported height (segment scales included) is the given one."""
    size_frames: int = 15
    """Without ``size_upright``: frames over which a ground-plane height estimate is refined (median) after a track
    appears. With it: the samples over which the median is taken every frame (later, every fifth sample)."""
    size_upright: bool = True
    """Refine the size (median) from the frames in which the track's fit stands upright, from its first frames on
    and as the track goes on: a person first seen crouching, sitting down, partly hidden or far away is sized from
    the frames that show their stature (the spawn's estimate is the first sample)."""
    depth_fraction: float | None = None
    """Eq. 2's H_trs3D as a fraction of size; None takes the skeleton's own torso length (paper: 0.3)."""
    lost_velocity_decay: float = 0.7
    """Per-frame decay of the extrapolated velocity of a lost track."""
    min_person_px: float = 12.0
    """Candidates whose visible keypoints span less than this [px] are ignored."""
    lm_lambda: float = 1.0e-2
    """Initial Levenberg–Marquardt damping."""
    gradient_step: float = 0.5
    """Gradient-ascent step, a fraction of the Jacobi-preconditioned Newton step."""
    capacity: int = 16
    """Initial number of person slots; doubles when full."""
    w_floor: float = 100.0
    """Weight of the floor-penetration term [1/m²] where the floor is known (extrinsics or self-calibration): a foot
    10 cm below the floor costs as much as one keypoint far off (not in the paper: 0 there). Chosen on the eval:
    stiffer (2500) costs 4 mm of MPJPE, as noisy feet are then pushed up."""
    w_contact: float = 50.0
    """Weight of the floor-contact term [1/m²]: a person's lowest foot point 14 cm off the floor costs as much as one
    keypoint far off; it keeps standing and walking people from drifting along the viewing ray (not in the paper).
    On the eval it halves the absolute root error (251 → 124 mm) at no cost in MPJPE (86.3 → 85.7 mm)."""
    self_calibrate: bool = True
    """With a camera without extrinsics: estimate the floor (camera height, pitch, roll) from the people seen, online
    from the first upright people on, and use it for sizing and world output (:mod:`wtrack.calibration`)."""
    estimate_focal: bool = False
    """With self-calibration: estimate the focal length too (when it was not given, only the image size)."""
    calibration_interval: int = 15
    """Frames between two self-calibration updates (the estimate is refined as evidence accumulates)."""

    def __post_init__(self) -> None:
        self.solver = Solver(self.solver)
        self.height_of  # noqa: B018 (parses and checks ``heights``: ValueError now, not at the first spawn)
        checks = {
            "iterations": self.iterations >= 0,
            "settled_iterations": self.settled_iterations >= 0,
            "w_limit": self.w_limit >= 0,
            "w_smooth": self.w_smooth is None or self.w_smooth >= 0,
            "smooth_translation_scale": self.smooth_translation_scale > 0,
            "sigma_fraction": self.sigma_fraction > 0,
            "sigma_anneal_new": self.sigma_anneal_new >= 1,
            "alpha": 0 <= self.alpha <= 1,
            "max_age": self.max_age >= 0,
            "reid_frames": self.reid_frames >= 0,
            "dormant_match_frames": self.dormant_match_frames >= 0,
            "confirm_frames": self.confirm_frames >= 1,
            "min_reid_hits": self.min_reid_hits >= 0,
            "min_hit_ratio": 0 <= self.min_hit_ratio <= 1,
            "merge_cost": self.merge_cost >= 0,
            "merge_frames": self.merge_frames >= 1,
            "w_appearance": self.w_appearance >= 0,
            "appearance_veto": 0 < self.appearance_veto <= 1,
            "reid_distance": self.reid_distance > 0,
            "gate": self.gate > 0,
            "size_frames": self.size_frames >= 1,
            "capacity": self.capacity >= 1,
            "calibration_interval": self.calibration_interval >= 1,
            "w_floor": self.w_floor >= 0,
            "w_contact": self.w_contact >= 0,
            "lost_velocity_decay": 0 <= self.lost_velocity_decay <= 1,
            "velocity_damping": 0 <= self.velocity_damping <= 1,
            "filter_cutoff": self.filter_cutoff > 0,
            "filter_beta": self.filter_beta >= 0,
            "fps": math.isfinite(self.fps) and self.fps > 0,
            "w_pose": self.w_pose is None or self.w_pose >= 0,
            "w_prior": self.w_prior >= 0,
            "segment_memory": self.segment_memory >= 0,
            "width_evidence": 0 < self.width_evidence <= 1,
            "segment_prior_frames": math.isfinite(self.segment_prior_frames) and self.segment_prior_frames > 0,
            "segment_pose_gate": self.segment_pose_gate > 0,
            "stature_prior": math.isfinite(self.stature_prior) and self.stature_prior >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError("TrackerConfig: invalid " + ", ".join(f"{k}={getattr(self, k)!r}" for k in bad))
        if self.size is not None and not self.size > 0:
            raise ValueError(f"TrackerConfig: size must be > 0 [m], got {self.size}")
        pop = self.population_height
        if pop is not None and not (math.isfinite(pop) and pop > 0):
            raise ValueError(f"TrackerConfig: population_height must be > 0 [m], got {self.population_height}")

    def mean_size(self, skeleton) -> float:
        """The population's mean size [m]: ``size`` where given, else ``population_height``, else the skeleton's
        default size."""
        for v in (self.size, self.population_height):
            if v is not None:
                return float(v)
        return float(skeleton.size_default)

    @classmethod
    def paper(cls, **overrides) -> TrackerConfig:
        """The paper's settings: α = 0.5, w_L = 0.1, w_A = 0.05, gradient ascent, delete at once, torso 0.3·H."""
        base = cls(
            solver=Solver.GRADIENT,
            iterations=100,
            settled_iterations=0,  # the paper's fixed count for every person
            gradient_step=0.25,
            w_limit=0.1,
            w_smooth=0.05,
            w_pose=0.0,
            pose_prior="none",
            pose_hypotheses=False,
            recover_locked=False,
            limb_checks=0,
            adapt_segments=False,
            velocity_damping=1.0,
            alpha=0.5,
            max_age=0,
            reid_frames=0,
            dormant_match_frames=0,
            score_calibration=False,
            confirm_frames=1,
            min_reid_hits=0,
            min_hit_ratio=0.0,
            merge_cost=0.0,
            w_appearance=0.0,
            depth_order=False,
            depth_fraction=0.3,
            w_floor=0.0,
            w_contact=0.0,
            output_filter=False,
        )
        return replace(base, **overrides)

    def resolved(self, skeleton) -> TrackerConfig:
        """This config with the prior weights left as None filled from the skeleton file (or the defaults)."""
        t = getattr(skeleton, "tracking", {}) or {}
        return replace(
            self,
            w_pose=self.w_pose if self.w_pose is not None else t.get("w_pose", 1.0),
            w_smooth=self.w_smooth if self.w_smooth is not None else t.get("w_smooth", 0.5),
        )

    @property
    def height_of(self) -> dict[int, float]:
        """``heights`` parsed: track id → stature [m]."""
        out: dict[int, float] = {}
        for item in (self.heights or "").split(","):
            if not item.strip():
                continue
            tid, sep, m = item.partition(":")
            try:
                tid_i, m_f = int(tid), float(m)
            except ValueError:
                tid_i, m_f = -1, float("nan")
            if not sep or tid_i < 0 or not (0.3 <= m_f <= 3.0):
                raise ValueError(f"heights {item.strip()!r}: expected ID:METRES, a track id and a stature of "
                                 "0.3-3.0 m, e.g. 0:1.62,3:1.80")  # fmt: skip
            out[tid_i] = m_f
        return out

    def replace(self, **changes) -> TrackerConfig:
        return replace(self, **changes)

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]


def config_fields() -> list[tuple[str, str, object, str]]:
    """(name, type, default, first sentence of its docstring) of every :class:`TrackerConfig` setting."""
    import ast
    import inspect
    import typing

    hints = typing.get_type_hints(TrackerConfig)
    tree = ast.parse(inspect.getsource(TrackerConfig))
    docs: dict[str, str] = {}
    body = tree.body[0].body
    for a, b in zip(body, body[1:], strict=False):
        if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
            docs[a.target.id] = " ".join(str(b.value.value).split()).split(". ")[0].rstrip(".")
    defaults = TrackerConfig()
    out = []
    for f in fields(TrackerConfig):
        import typing as _t

        args = [a for a in _t.get_args(hints[f.name]) if a is not type(None)] or [hints[f.name]]
        name = _kind(args[0]).removeprefix("a ").removeprefix("an ")
        if type(None) in _t.get_args(hints[f.name]):
            name += " or none"
        default = getattr(defaults, f.name)
        out.append((f.name, name, default.value if isinstance(default, Enum) else default, docs.get(f.name, "")))
    return out


def apply_settings(config: TrackerConfig, settings: list[str]) -> TrackerConfig:
    """``config`` with ``key=value`` settings applied (``--set``); ValueError in one line for an unknown key, a value
    of the wrong type or one outside its range."""
    import typing

    hints = typing.get_type_hints(TrackerConfig)
    changes = {}
    for item in settings:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected key=value (see --help-config)")
        if key not in hints:
            raise ValueError(f"--set {key}: no such tracker setting (see --help-config)")
        changes[key] = _coerce(key, text, hints[key])
    try:
        return replace(config, **changes)
    except (TypeError, ValueError) as e:
        raise ValueError(f"--set: {e}") from None


def _coerce(key: str, text: str, hint) -> object:
    import types
    import typing

    args = typing.get_args(hint)
    optional = type(None) in args
    if key == "pose_prior":  # "none" is a value here (no learned prior); the skeleton's own prior is "default"
        return None if text.lower() == "default" else text
    if optional and text.lower() in ("none", "null", ""):
        return None
    base = next((a for a in args if a is not type(None)), hint) if args else hint
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        # Solver | str and the like: the first non-None member decides.
        base = next(a for a in args if a is not type(None))
    try:
        if base is bool:
            low = text.lower()
            if low not in ("true", "false", "1", "0", "yes", "no", "on", "off"):
                raise ValueError
            return low in ("true", "1", "yes", "on")
        if base is int:
            return int(text)
        if base is float:
            v = float(text)
            if v != v or v in (float("inf"), float("-inf")):
                raise ValueError
            return v
        if isinstance(base, type) and issubclass(base, Enum):
            return base(text)
        return text
    except ValueError:
        raise ValueError(f"--set {key}={text}: expected {_kind(base)}{' or none' if optional else ''}") from None


def _kind(base) -> str:
    if base is bool:
        return "true or false"
    if base is int:
        return "an integer"
    if base is float:
        return "a finite number"
    if isinstance(base, type) and issubclass(base, Enum):
        return "one of " + ", ".join(m.value for m in base)
    return "text"
