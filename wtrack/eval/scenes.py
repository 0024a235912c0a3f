"""Virtual scenes made of real motion capture, seen by a virtual camera through a detector-like noise model.

A scene places 1–8 mocap clips on the floor (rotated, shifted, time-offset; a two-person clip keeps its shared
frame), looks at them with a camera 1.2–2 m up, pitched down, optionally with lens distortion, and produces the
2D candidates a real detector would: per-keypoint noise scaled by the person's size (larger at wrists and
ankles), confidences that fall with the error, dropouts, occlusion by nearer people, occasional left/right swaps,
false positives, off-image keypoints removed, a shuffled order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..camera import Camera, look_at
from ..skeleton import Skeleton, load_skeleton
from ..synth import append_frame
from ..types import Detections
from .mocap import MocapClip

NOISE_LEVELS = {"low": 0.004, "realistic": 0.012, "heavy": 0.025}
"""Keypoint noise σ as a fraction of the person's pixel height (torso keypoints; wrists/ankles ×2). Dropouts, limb
swaps and false candidates grow in proportion; ``heavy`` also scales every confidence by ``HEAVY_CONFIDENCE`` (a
detector whose keypoint scores average 0.4-0.45, as a small model on hard footage gives)."""

HEAVY_CONFIDENCE = 0.65

CORRELATED_SHARE = 0.6
"""``correlated`` noise: the share of the keypoint error's variance that persists over frames (the rest is drawn
afresh each frame). A detector's errors on one person are not independent from frame to frame: the same pose, blur
and clothing give the same offsets for a while, which averaging over frames does not remove."""
CORRELATED_SECONDS = 0.5
"""``correlated`` noise: the persisting part's correlation time [s] (an AR(1) process per person and keypoint,
ρ = exp(−1 / (seconds · fps)) per frame)."""

HIDDEN_FRACTION = 0.8
"""A person with at least this fraction of their in-image keypoints inside nearer people's boxes is not detected at
all (a real detector misses someone mostly hidden) and does not count as fully visible."""

# Per-site noise multipliers (wrists and ankles are the hardest for 2D detectors).
SITE_NOISE = {"l_wrist": 2.0, "r_wrist": 2.0, "l_ankle": 1.6, "r_ankle": 1.6, "l_elbow": 1.5, "r_elbow": 1.5,
              "l_knee": 1.3, "r_knee": 1.3, "l_big_toe": 1.8, "r_big_toe": 1.8, "l_small_toe": 1.8,
              "r_small_toe": 1.8, "l_heel": 1.6, "r_heel": 1.6, "nose": 0.7, "l_eye": 0.6, "r_eye": 0.6,
              "l_ear": 0.8, "r_ear": 0.8}  # fmt: skip


@dataclass
class Placement:
    """One clip in a scene: rotated by ``yaw`` [rad] about world Z, moved by ``shift`` [m], starting at scene frame
    ``start`` from clip frame ``clip_start`` (``loop`` plays a short clip back and forth). Clips recorded together
    (the salsa couple) get the same yaw and shift. ``hidden``: scene frames [a, b) in which the person is not
    detected at all (behind a wall, or out of view) and not scored. ``stop``: the scene frame from which the
    placement is gone. ``person``: the truth id (default: the placement's index), so that two placements can be one
    person (who walks out of view and comes back later)."""

    clip: MocapClip
    yaw: float = 0.0
    shift: tuple[float, float] = (0.0, 0.0)
    start: int = 0
    clip_start: int = 0
    loop: bool = False
    hidden: tuple[int, int] | None = None
    stop: int | None = None
    person: int | None = None

    def clip_frame(self, f: int) -> int | None:
        """The clip frame shown at scene frame ``f``, None before the start or past the clip's end."""
        if self.stop is not None and f >= self.stop:
            return None
        k = f - self.start + self.clip_start
        if self.loop and self.clip.frames > 1 and f >= self.start:
            # Back and forth (a palindrome), not from the end back to the start: a wrap-around would teleport the
            # person in mid-scene, which the tracker rightly takes for someone new (an identity switch that no
            # real video has).
            period = 2 * (self.clip.frames - 1)
            k %= period
            if k >= self.clip.frames:
                k = period - k
        if k < 0 or k >= self.clip.frames or f < self.start:
            return None
        return k


@dataclass
class NoiseModel:
    """Detector-like corruption of exact keypoints.

    Attributes:
        level: σ as a fraction of the person's pixel height (see NOISE_LEVELS).
        dropout: probability a keypoint is missing.
        swap: probability per person-frame that a left/right limb pair is swapped.
        false_positive: expected false candidates per frame.
        occlusion: keypoints inside a nearer person's box are missing with this probability (else noisier).
        confidence_scale: every keypoint confidence is multiplied by this (a detector's own score scale).
    """

    level: float = NOISE_LEVELS["realistic"]
    dropout: float = 0.03
    swap: float = 0.01
    false_positive: float = 0.05
    occlusion: float = 0.5
    confidence_scale: float = 1.0
    persistent: float = 0.0
    """Share of the keypoint error's variance that persists over frames (0: every frame's error independent)."""
    persist_seconds: float = CORRELATED_SECONDS
    """Correlation time [s] of the persisting share."""

    @classmethod
    def named(cls, name: str) -> NoiseModel:
        if name == "none":
            return cls(0.0, 0.0, 0.0, 0.0, 0.0)
        if name == "correlated":  # realistic's σ, dropouts and swaps, most of the error persisting over frames
            return replace(cls.named("realistic"), persistent=CORRELATED_SHARE)
        if name not in NOISE_LEVELS:
            raise ValueError(f"unknown noise level '{name}' (known: none, {', '.join(NOISE_LEVELS)}, correlated)")
        scale = NOISE_LEVELS[name] / NOISE_LEVELS["realistic"]
        conf = HEAVY_CONFIDENCE if name == "heavy" else 1.0
        return cls(NOISE_LEVELS[name], 0.03 * scale, 0.01 * scale, 0.05 * scale, 0.5, conf)


@dataclass
class MocapScene:
    """Per-frame detections and the truth (as the synthetic Scene: truth_joints, truth_ids, fully_visible)."""

    name: str
    camera: Camera
    layout: str
    fps: float
    sizes: dict[int, float]
    frames: list[Detections] = field(default_factory=list)
    truth_joints: list[dict[int, np.ndarray]] = field(default_factory=list)
    truth_ids: list[list[int]] = field(default_factory=list)
    fully_visible: list[set[int]] = field(default_factory=list)


def scene_camera(height: float = 1.6, pitch_deg: float = 8.0, fov_deg: float = 60.0, width: int = 1280,
                 image_height: int = 720, dist: list[float] | None = None) -> Camera:  # fmt: skip
    """A camera ``height`` m up at the origin looking along +y, pitched down by ``pitch_deg``."""
    target = np.array([0.0, 6.0, height - 6.0 * np.tan(np.radians(pitch_deg))])
    R, t = look_at(np.array([0.0, 0.0, height]), target)
    base = Camera.from_fov(width, image_height, fov_deg)
    return Camera(base.fx, base.fy, base.cx, base.cy, width, image_height, dist=dist, R=R, t=t)


def _left_right_pairs(names: list[str]) -> list[tuple[int, int]]:
    out = []
    for i, n in enumerate(names):
        if n.startswith("l_") and "r_" + n[2:] in names:
            out.append((i, names.index("r_" + n[2:])))
    return out


def render(
    name: str,
    placements: list[Placement],
    frames: int,
    camera: Camera,
    noise: NoiseModel,
    *,
    layout: str = "body25",
    skeleton: Skeleton | None = None,
    seed: int = 0,
) -> MocapScene:
    """Render placed clips into detections; person ids are the placements' indices."""
    skel = skeleton or load_skeleton()
    rng = np.random.default_rng(seed)
    sites = skel.layout_sites(layout)
    kp_names = skel.layouts[layout]
    K = len(sites)
    mult = np.array([SITE_NOISE.get(n, 1.0) for n in kp_names])
    limb_pairs = _left_right_pairs(kp_names)
    arm = [(a, b) for a, b in limb_pairs if any(k in kp_names[a] for k in ("shoulder", "elbow", "wrist"))]
    leg = [(a, b) for a, b in limb_pairs if any(k in kp_names[a] for k in ("hip", "knee", "ankle", "toe", "heel"))]
    person = [i if p.person is None else p.person for i, p in enumerate(placements)]
    scene = MocapScene(
        name, camera, layout, placements[0].clip.fps, {person[i]: p.clip.stature for i, p in enumerate(placements)}
    )
    # The persisting part of each person's keypoint error (``noise.persistent``): an AR(1) state per person of unit
    # variance [K, 2], drawn from its own generator so that the other noise levels' draws stay as they were.
    rho = float(np.exp(-1.0 / max(noise.persist_seconds * scene.fps, 1e-9))) if noise.persistent > 0 else 0.0
    persist_rng = np.random.default_rng([seed, 1]) if noise.persistent > 0 else None
    persisting: dict[int, np.ndarray] = {}
    for f in range(frames):
        if persist_rng is not None:
            for pid in set(person):
                prev = persisting.get(pid)
                fresh = persist_rng.normal(0.0, 1.0, (K, 2))
                persisting[pid] = fresh if prev is None else rho * prev + np.sqrt(1.0 - rho * rho) * fresh
        people = []
        for pid, pl in zip(person, placements, strict=True):
            k = pl.clip_frame(f)
            if k is None:
                continue
            if pl.hidden is not None and pl.hidden[0] <= f < pl.hidden[1]:
                continue
            c, s = np.cos(pl.yaw), np.sin(pl.yaw)
            Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            sh = np.array([pl.shift[0], pl.shift[1], 0.0])
            j_w = pl.clip.joints[k] @ Rz.T + sh
            s_w = pl.clip.sites[k][sites] @ Rz.T + sh
            j_c = camera.world_to_cam(j_w)
            s_c = camera.world_to_cam(s_w)
            if np.nanmin(s_c[:, 2]) < 0.3:
                continue
            px = camera.project(s_c, distort=True)
            people.append((pid, j_c, s_c, px))
        # Nearer people occlude farther ones: boxes of exact keypoints, shrunk a little.
        people.sort(key=lambda p: np.nanmean(p[2][:, 2]))
        boxes = []
        kps, confs, ids, truth, full = [], [], [], {}, set()
        for pid, j_c, _s_c, px in people:
            inside = camera.in_image(px) & np.all(np.isfinite(px), axis=-1)
            if not inside.any():
                boxes.append(None)
                continue
            vis = px[inside]
            lo, hi = vis.min(0), vis.max(0)
            pad = 0.1 * (hi - lo)
            occluded = np.zeros(K, bool)
            for b in boxes:
                if b is not None:
                    occluded |= np.all((px > b[0]) & (px < b[1]), axis=1)
            boxes.append((lo + pad, hi - pad))
            truth[pid] = j_c
            if (occluded & inside).sum() >= HIDDEN_FRACTION * inside.sum():
                continue  # mostly hidden behind nearer people: not detected
            if inside.all():
                full.add(pid)
            h_px = max(float(vis[:, 1].max() - vis[:, 1].min()), 1.0)
            sigma = noise.level * h_px * mult
            err = rng.normal(0.0, 1.0, (K, 2))
            if persist_rng is not None:
                err = np.sqrt(1.0 - noise.persistent) * err + np.sqrt(noise.persistent) * persisting[pid]
            err = err * sigma[:, None]
            conf = np.clip(0.95 - 8.0 * np.linalg.norm(err, axis=1) / h_px + rng.normal(0, 0.05, K), 0.05, 1.0)
            conf = conf * noise.confidence_scale
            obs = px + err
            drop = rng.random(K) < noise.dropout
            occ_drop = occluded & (rng.random(K) < noise.occlusion)
            obs = np.where((occluded & ~occ_drop)[:, None], obs + rng.normal(0, 3 * noise.level * h_px, (K, 2)), obs)
            conf = np.where(occluded & ~occ_drop, conf * 0.4, conf)
            conf = np.where(drop | occ_drop | ~inside, 0.0, conf)
            if noise.swap > 0 and rng.random() < noise.swap:
                pairs = arm if rng.random() < 0.5 else leg
                for a, b in pairs:
                    obs[[a, b]] = obs[[b, a]]
                    conf[[a, b]] = conf[[b, a]]
            kps.append(np.where(np.isfinite(obs), obs, 0.0))
            confs.append(conf)
            ids.append(pid)
        n_fp = rng.poisson(noise.false_positive) if noise.false_positive > 0 else 0
        for _ in range(n_fp):
            # A ghost: a detected person's keypoints, shifted and with low confidence (a typical detector false hit).
            if kps:
                src = rng.integers(len(kps))
                ghost = kps[src] + rng.normal(0, 1, 2) * 0.3 * camera.width / 4
                gconf = np.clip(confs[src] * rng.uniform(0.2, 0.6), 0, 1)
            else:
                ghost = rng.uniform([0, 0], [camera.width, camera.height], (K, 2))
                gconf = rng.uniform(0.05, 0.4, K) * noise.confidence_scale
            kps.append(ghost)
            confs.append(np.where(camera.in_image(ghost), gconf, 0.0))
            ids.append(-1)
        append_frame(scene, f, K, kps, confs, ids, rng.permutation(len(ids)), truth, full)
    return scene
