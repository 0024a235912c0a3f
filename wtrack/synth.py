"""Procedural multi-person scenes made from the skeleton itself: exact 3D truth and its 2D keypoints.

People walk along straight floor paths (in, across, out of view), stand, or wave, with a procedural gait; the
camera has extrinsics (world Z up, floor z = 0). Used by the tests, the example and ``wtrack demo``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import Camera, look_at
from .kernels import DofKind
from .skeleton import Skeleton, load_skeleton
from .types import Detections

EVAL_JOINTS = (
    "pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_shoulder", "r_shoulder",
    "l_elbow", "r_elbow", "l_wrist", "r_wrist", "neck", "head",
)  # fmt: skip
"""The joints every accuracy figure is computed on (observable from body keypoints; hands and toe tips are not)."""


@dataclass
class PersonSpec:
    """One synthetic person.

    Attributes:
        size: height [m].
        start, end: world floor positions [m] (x, y) at the first and last frame of its appearance.
        first, last: frame range (inclusive) in which the person exists.
        motion: ``"walk"``, ``"stand"``, ``"wave"``, ``"crouch"`` or ``"sit"`` (the last two: knees deeply bent,
            or thighs level as on a chair; not upright).
        facing: heading [rad] for ``stand``/``wave`` (0 = +x); walkers face their direction of travel.
        phase: gait phase offset [rad].
        proportions: the person's segment scales (skeleton DOF name, such as ``"scale.shoulders"``, → value: the
            segment's length is the table's × (1 + value)); the table's where absent.
    """

    size: float
    start: tuple[float, float]
    end: tuple[float, float]
    first: int = 0
    last: int = 10**9
    motion: str = "walk"
    facing: float = 0.0
    phase: float = 0.0
    proportions: dict[str, float] = field(default_factory=dict)


@dataclass
class Scene:
    """A synthetic sequence: per-frame Detections and the truth they were made from.

    Attributes:
        truth_joints: per frame, {person id: camera-frame joint positions [J, 3] [m]}.
        truth_ids: per frame, the person id of each candidate in that frame's Detections (its order).
        fully_visible: per frame, the ids whose every keypoint lies inside the image.
    """

    camera: Camera
    skeleton: Skeleton
    layout: str
    fps: float
    persons: list[PersonSpec]
    frames: list[Detections] = field(default_factory=list)
    truth_joints: list[dict[int, np.ndarray]] = field(default_factory=list)
    truth_ids: list[list[int]] = field(default_factory=list)
    fully_visible: list[set[int]] = field(default_factory=list)


def default_camera(width: int = 1280, height: int = 720, fov_deg: float = 60.0, cam_height: float = 1.6) -> Camera:
    """A camera 1.6 m up at the world origin looking along +y, pitched a little down at a point 6 m away."""
    R, t = look_at(np.array([0.0, 0.0, cam_height]), np.array([0.0, 6.0, 1.0]))
    base = Camera.from_fov(width, height, fov_deg)
    return Camera(base.fx, base.fy, base.cx, base.cy, width, height, R=R, t=t)


def _dof_index(skel: Skeleton) -> dict[str, int]:
    return {n: i for i, n in enumerate(skel.dof_names)}


def pose_dofs(skel: Skeleton, motion: str, t: float, phase: float, speed: float) -> np.ndarray:
    """Joint rotations [rad] (root DOFs zero) of a procedural motion at time t [s]."""
    ix = _dof_index(skel)
    dof = np.zeros(skel.dof_count)

    def put(name: str, value: float) -> None:
        if name in ix:
            dof[ix[name]] = value

    if motion == "walk":
        amp = min(1.0, speed / 1.3)
        ph = 2 * np.pi * 0.9 * t + phase
        s = np.sin(ph)
        put("l_hip.rx", -0.4 * amp * s - 0.18 * amp)  # thighs forward on average: the feet stay under the body
        put("r_hip.rx", 0.4 * amp * s - 0.18 * amp)
        put("l_knee.r", 0.12 + 0.55 * amp * max(0.0, np.sin(ph + 1.3)))
        put("r_knee.r", 0.12 + 0.55 * amp * max(0.0, np.sin(ph + 1.3 + np.pi)))
        put("l_ankle.rx", 0.15 * amp * s)
        put("r_ankle.rx", -0.15 * amp * s)
        put("l_shoulder.rx", 0.35 * amp * s)
        put("r_shoulder.rx", -0.35 * amp * s)
        put("l_shoulder.rz", 0.12)
        put("r_shoulder.rz", -0.12)
        put("l_elbow.r", 0.35 + 0.2 * amp * max(0.0, -s))
        put("r_elbow.r", 0.35 + 0.2 * amp * max(0.0, s))
        put("chest.ry", 0.1 * amp * s)
        put("spine.rx", 0.05)
    elif motion == "wave":
        # The arm rises over the first second (t counts from the person's first frame), then waves.
        w = 2 * np.pi * 1.2 * t + phase
        rise = min(1.0, t / 1.0)
        put("r_shoulder.rz", rise * (-2.3 + 0.1 * np.sin(w)))
        put("r_shoulder.rx", -0.3 * rise)
        put("r_elbow.r", rise * (0.9 + 0.5 * np.sin(w)))
        put("l_shoulder.rz", 0.15)
        put("l_elbow.r", 0.2)
        put("neck.ry", 0.2 * np.sin(0.5 * w))
        put("l_knee.r", 0.05)
        put("r_knee.r", 0.05)
    elif motion in ("crouch", "sit"):
        # Deep knee bend with the trunk leaning forward, or sitting on a chair-high seat (thighs level), with a
        # slow bob; make_scene puts the feet on the floor.
        bob = 0.1 * np.sin(2 * np.pi * 0.4 * t + phase)
        hip, knee, lean = (-1.9 + bob, 2.2 + bob, 0.5) if motion == "crouch" else (-1.5, 1.5 + bob, 0.1)
        for side in ("l", "r"):
            put(f"{side}_hip.rx", hip)
            put(f"{side}_knee.r", knee)
            put(f"{side}_elbow.r", 0.6)
        put("spine.rx", lean)
        put("l_shoulder.rz", 0.2)
        put("r_shoulder.rz", -0.2)
    else:  # stand: a little sway
        put("spine.rz", 0.03 * np.sin(2 * np.pi * 0.3 * t + phase))
        put("l_elbow.r", 0.15)
        put("r_elbow.r", 0.15)
        put("l_knee.r", 0.05)
        put("r_knee.r", 0.05)
    return dof


def make_scene(
    persons: list[PersonSpec],
    frames: int,
    *,
    camera: Camera | None = None,
    layout: str = "body25",
    fps: float = 30.0,
    noise_px: float = 0.0,
    dropout: float = 0.0,
    skeleton: Skeleton | None = None,
    seed: int = 0,
    shuffle: bool = True,
) -> Scene:
    """Render ``persons`` for ``frames`` frames into Detections, with the truth.

    Args:
        noise_px: standard deviation of Gaussian keypoint noise [px] (0 for exact keypoints).
        dropout: probability that a keypoint is missing (confidence 0).
    """
    skel = skeleton or load_skeleton()
    cam = camera or default_camera()
    rng = np.random.default_rng(seed)
    sites = skel.layout_sites(layout)
    K = len(sites)
    rest = skel.rest_joint_positions()
    pelvis_height = -min(rest[:, 1].min(), skel.rest_site_positions()[:, 1].min())
    R_wc = cam.R if cam.R is not None else np.eye(3)
    t_wc = cam.t if cam.t is not None else np.zeros(3)
    scene = Scene(camera=cam, skeleton=skel, layout=layout, fps=fps, persons=persons)
    for f in range(frames):
        kps, confs, ids, truth, full = [], [], [], {}, set()
        for pid, spec in enumerate(persons):
            if not (spec.first <= f <= spec.last):
                continue
            span = max(min(spec.last, frames - 1) - spec.first, 1)
            a = (f - spec.first) / span
            start, end = np.asarray(spec.start, float), np.asarray(spec.end, float)
            xy = start + a * (end - start)
            vel = (end - start) * fps / span
            speed = float(np.linalg.norm(vel))
            heading = np.arctan2(vel[1], vel[0]) if spec.motion == "walk" and speed > 1e-6 else spec.facing
            t = (f - spec.first) / fps
            dof = pose_dofs(skel, spec.motion, t, spec.phase, speed)
            for name, value in spec.proportions.items():
                dof[skel.dof_names.index(name)] = value
            fwd = np.array([np.cos(heading), np.sin(heading), 0.0])
            up = np.array([0.0, 0.0, 1.0])
            left = np.cross(up, fwd)
            R_wb = np.stack([left, up, fwd], axis=1)
            bob = 0.015 * spec.size * np.cos(2 * (2 * np.pi * 0.9 * t + spec.phase)) if spec.motion == "walk" else 0.0
            root_w = np.array([xy[0], xy[1], pelvis_height * spec.size + bob - 0.01 * spec.size])
            dof[0:3] = R_wc @ root_w + t_wc
            base = Rotation.from_matrix(R_wc @ R_wb).as_quat()
            jp, jr = skel.forward_kinematics(dof, spec.size, base)
            if spec.motion in ("crouch", "sit"):
                # Lower the body until its lowest point (heel or toe) touches the floor.
                low = (skel.site_positions(jp, jr, spec.size, np.arange(len(skel.site_names))) - t_wc) @ R_wc
                dof[0:3] -= R_wc @ np.array([0.0, 0.0, low[:, 2].min()])
                jp, jr = skel.forward_kinematics(dof, spec.size, base)
            kp3 = skel.site_positions(jp, jr, spec.size, sites)
            if np.any(kp3[:, 2] < 0.2):
                continue  # behind or at the camera
            px = cam.project(kp3, distort=True)
            if noise_px > 0:
                px = px + rng.normal(0.0, noise_px, px.shape)
            inside = cam.in_image(px)
            if not inside.any():
                continue
            conf = np.where(inside, rng.uniform(0.75, 1.0, K) if noise_px > 0 else 0.95, 0.0)
            if dropout > 0:
                conf = np.where(rng.random(K) < dropout, 0.0, conf)
            truth[pid] = jp
            if inside.all():
                full.add(pid)
            kps.append(px)
            confs.append(conf)
            ids.append(pid)
        order = rng.permutation(len(ids)) if shuffle else np.arange(len(ids))
        append_frame(scene, f, K, kps, confs, ids, order, truth, full)
    return scene


def append_frame(scene, index: int, keypoint_count: int, kps: list, confs: list, ids: list[int], order: np.ndarray,
                 truth: dict, full: set) -> None:  # fmt: skip
    """Append one frame's candidates (in ``order``) and its truth to a Scene (or an evaluation's MocapScene).

    Args:
        kps, confs: per candidate, keypoints [K, 2] [px] and confidences [K]; ids: its person id (-1: false).
        truth: {person id: camera-frame joints [J, 3] [m]}; full: ids whose keypoints are all in the image.
    """
    if ids:
        det = Detections(np.stack(kps)[order], np.stack(confs)[order], scene.layout, index=index)
    else:
        det = Detections.empty(keypoint_count, scene.layout, index=index)
    scene.frames.append(det)
    scene.truth_ids.append([ids[i] for i in order])
    scene.truth_joints.append(truth)
    scene.fully_visible.append(full)


def random_motion(skel: Skeleton, frames: int, fps: float, rng: np.random.Generator, amplitude: float = 0.5,
                  skip: tuple[int, ...] = ()) -> np.ndarray:  # fmt: skip
    """Smooth joint-angle trajectories [frames, D] for any skeleton: a few sinusoids per DOF inside its limits.

    Root DOFs and segment scales stay 0 (the caller places the root); ``amplitude`` caps each angle's swing [rad].
    """

    D = skel.dof_count
    t = np.arange(frames)[:, None] / fps
    dof = np.zeros((frames, D))
    joint_rot = (skel.dof_joint > 0) & (skel.dof_kind == DofKind.ROTATION)
    for d in np.nonzero(joint_rot)[0]:
        if d in skip:
            continue
        lo, hi = max(skel.dof_lower[d], -amplitude), min(skel.dof_upper[d], amplitude)
        if hi <= lo:
            continue
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        f = rng.uniform(0.2, 0.8, 2)
        ph = rng.uniform(0, 2 * np.pi, 2)
        wave = 0.6 * np.sin(2 * np.pi * f[0] * t[:, 0] + ph[0]) + 0.4 * np.sin(2 * np.pi * f[1] * t[:, 0] + ph[1])
        dof[:, d] = mid + half * wave
    return dof


def make_object_scene(
    skel: Skeleton,
    layout: str,
    frames: int,
    *,
    size: float | None = None,
    camera: Camera | None = None,
    depth: float | None = None,
    fps: float = 30.0,
    noise_px: float = 0.0,
    amplitude: float = 0.5,
    generator: Skeleton | None = None,
    seed: int = 0,
) -> Scene:
    """One articulated object (hand, robot, ...) moving randomly in front of a camera without extrinsics.

    The object faces the camera (body +z toward it, +y up) with a slowly wandering root. ``generator`` draws the
    truth from another skeleton (for instance one with perturbed lengths) while ``skel`` defines the layout.
    """
    gen = generator or skel
    rng = np.random.default_rng(seed)
    cam = camera or Camera.from_fov(1280, 720, 60.0)
    size = size or gen.size_default
    depth = depth or 4.0 * size / np.tan(np.radians(30.0))  # the object spans about a quarter of the image width
    sites = gen.layout_sites(layout)
    dof = random_motion(gen, frames, fps, rng, amplitude)
    t = np.arange(frames) / fps
    base = Rotation.from_euler("x", np.pi) * Rotation.from_euler("y", 0.0)  # body +y → camera −y, +z → camera −z
    spec = PersonSpec(size, (0.0, 0.0), (0.0, 0.0))
    scene = Scene(camera=cam, skeleton=skel, layout=layout, fps=fps, persons=[spec])
    for f in range(frames):
        d = dof[f].copy()
        d[0:3] = [0.1 * size * np.sin(0.7 * t[f]), 0.1 * size * np.cos(0.5 * t[f]), depth]
        wobble = Rotation.from_euler("yx", [0.35 * np.sin(0.4 * t[f]), 0.2 * np.sin(0.3 * t[f])])
        q = (base * wobble).as_quat()
        jp, jr = gen.forward_kinematics(d, size, q)
        kp = gen.site_positions(jp, jr, size, sites)
        px = cam.project(kp)
        if noise_px > 0:
            px = px + rng.normal(0, noise_px, px.shape)
        conf = np.where(cam.in_image(px), rng.uniform(0.7, 1.0, len(sites)) if noise_px > 0 else 0.95, 0.0)
        scene.frames.append(Detections(px[None], conf[None], layout, index=f))
        scene.truth_ids.append([0])
        scene.truth_joints.append({0: jp})
        scene.fully_visible.append({0} if np.all(conf > 0) else set())
    return scene


def crowd_scene(persons: int, frames: int, seed: int = 0, noise_px: float = 1.5) -> Scene:
    """``persons`` people walking back and forth across a 6 m wide, 4-9 m deep floor, all in view (BODY_25)."""
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(persons):
        y = 4.0 + 5.0 * (i + 0.5) / max(persons, 1)
        x0 = rng.uniform(-1.5, 1.5)
        specs.append(PersonSpec(rng.uniform(1.55, 1.95), (x0, y), (-x0, y + rng.uniform(-0.5, 0.5)), phase=i))
    return make_scene(specs, frames, layout="body25", noise_px=noise_px, seed=seed)


def solve_problem(slots: int, device: str | None = None, seed: int = 0):
    """A tracker's real per-frame solve (8 tracked people, BODY_25), its inputs replicated into ``slots`` slots.

    For tests and benchmarks of the solver alone. Returns (tracker, model, data): ``model`` and ``data`` live on
    ``device``, ``data`` holds the last frame's inputs (uploaded by the tracker's phases, not yet solved) and the
    warm start in ``data.dof``; every slot is active.
    """
    from .kernels import make_data
    from .model import model_for_config
    from .tracker import Tracker

    scene = crowd_scene(8, 25, seed=seed)
    tr = Tracker(scene.camera, None, layout="body25", device="cpu")
    for det in scene.frames[:-1]:
        tr.update(det)
    frame = tr.begin(scene.frames[-1])
    tr.launcher.predict()
    tr.plan(frame)
    src = {k: v.numpy() for k, v in tr.data.arrays().items()}
    reps = np.resize(np.nonzero(src["inputs.active"] > 0)[0], slots)
    model = model_for_config(tr.skeleton, tr.layout, tr.config, device)
    data = make_data(model, slots, device=device)
    for name, arr in data.arrays().items():
        arr.assign(src[name][reps])
    return tr, model, data
