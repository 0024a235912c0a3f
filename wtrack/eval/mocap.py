"""Motion-capture clips as ground truth: rig joint names → wtrack's evaluation joints and 2D keypoint sites.

The rigs of the CMU (subject 131 and the TMoCo re-save; cgspeed, DAZ and ASF-named training clips), CMU salsa
(generic retargeted) and Bandai Namco clips are recognised by their joint names. Keypoints that are joints
(shoulders, hips, ...) are the mapped joints; face and foot keypoints are rigid offsets in the head and foot
frames (wtrack's own site fractions of stature), so the detections are made the same way for every rig. ``pelvis``
is the mid-point of the hips and ``neck`` the mid-point of the shoulders, as in wtrack's skeleton and the OpenPose
keypoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..skeleton import Skeleton, load_skeleton
from .bvh import BVH, WORLD_FROM_BVH, detect_scale, read_bvh

CANDIDATES = {
    "l_hip": ["LeftHip", "LeftUpLeg", "lThigh", "UpperLeg_L", "lfemur"],
    "r_hip": ["RightHip", "RightUpLeg", "rThigh", "UpperLeg_R", "rfemur"],
    "l_knee": ["LeftKnee", "LeftLeg", "lShin", "LowerLeg_L", "ltibia"],
    "r_knee": ["RightKnee", "RightLeg", "rShin", "LowerLeg_R", "rtibia"],
    "l_ankle": ["LeftAnkle", "LeftFoot", "lFoot", "Foot_L", "lfoot"],
    "r_ankle": ["RightAnkle", "RightFoot", "rFoot", "Foot_R", "rfoot"],
    "l_toe": ["LeftToe", "LeftToeBase", "Toes_L", "lFoot_end", "ltoes"],
    "r_toe": ["RightToe", "RightToeBase", "Toes_R", "rFoot_end", "rtoes"],
    "l_shoulder": ["LeftArm", "lShldr", "UpperArm_L", "LeftShoulder", "lhumerus"],
    "r_shoulder": ["RightArm", "rShldr", "UpperArm_R", "RightShoulder", "rhumerus"],
    "l_elbow": ["LeftForeArm", "LeftElbow", "lForeArm", "LowerArm_L", "lradius"],
    "r_elbow": ["RightForeArm", "RightElbow", "rForeArm", "LowerArm_R", "rradius"],
    "l_wrist": ["LeftHand", "LeftWrist", "lHand", "Hand_L", "lwrist"],
    "r_wrist": ["RightHand", "RightWrist", "rHand", "Hand_R", "rwrist"],
    "head": ["Head", "head"],
}
# Sites whose 3D position is a rigid offset from a frame: site → (wtrack joint carrying it, mocap frame joint).
FACE_SITES = ("nose", "l_eye", "r_eye", "l_ear", "r_ear", "head_top")
FOOT_SITES = {"l_big_toe": "l", "l_small_toe": "l", "l_heel": "l", "r_big_toe": "r", "r_small_toe": "r", "r_heel": "r"}


@dataclass
class MocapClip:
    """A clip resampled to ``fps``, in metres, wtrack's world frame (Z up), the floor at z = 0.

    Attributes:
        joints: wtrack joint positions [F, J, 3] (NaN for joints the rig does not define).
        sites: every site of the skeleton [F, S, 3] that the rig allows (NaN otherwise).
        stature: the performer's height [m]: the clip's limb and torso lengths over the table fractions.
    """

    name: str
    fps: float
    joints: np.ndarray
    sites: np.ndarray
    stature: float
    unit: str

    @property
    def frames(self) -> int:
        return self.joints.shape[0]


def _find(bvh: BVH, names: list[str]) -> int:
    for n in names:
        if n in bvh.names:
            return bvh.index(n)
    raise ValueError(f"{bvh.path}: rig has none of {names}")


def load_clip(path: str | Path, fps: float = 30.0, skeleton: Skeleton | None = None) -> MocapClip:
    """Read a BVH clip and express it as wtrack joints and sites at ``fps`` frames per second."""
    return _load_clip(str(path), float(fps), skeleton.path if skeleton else None)


@lru_cache(maxsize=64)
def _load_clip(path: str, fps: float, skel_path: str | None) -> MocapClip:
    skel = load_skeleton(skel_path) if skel_path else load_skeleton()
    bvh = read_bvh(path)
    idx = {k: _find(bvh, v) for k, v in CANDIDATES.items()}
    unit, scale = detect_scale(bvh, bvh.names[idx["head"]], [bvh.names[idx["l_ankle"]], bvh.names[idx["r_ankle"]]])
    step = max(1, int(round(bvh.fps / fps)))
    frames = np.arange(0, len(bvh.motion), step)
    pos, _ = bvh.global_transforms(frames)
    pos = pos * scale @ WORLD_FROM_BVH.T
    F = len(frames)
    J = skel.joint_count
    joints = np.full((F, J, 3), np.nan)
    for name, j in idx.items():
        joints[:, skel.joint_index(name)] = pos[:, j]
    li, ri = skel.joint_index("l_hip"), skel.joint_index("r_hip")
    ls, rs = skel.joint_index("l_shoulder"), skel.joint_index("r_shoulder")
    joints[:, skel.joint_index("pelvis")] = 0.5 * (joints[:, li] + joints[:, ri])
    joints[:, skel.joint_index("neck")] = 0.5 * (joints[:, ls] + joints[:, rs])
    # The floor: a low percentile of each frame's lowest joint, not the lowest of all — the cgspeed conversions open
    # with a reference pose whose root sits anywhere (CMU 13_29's first frame is 0.18 m below the rest).
    floor = float(np.percentile(np.nanmin(joints[:, :, 2], axis=1), 2.0))
    joints[..., 2] -= floor
    pos[..., 2] -= floor

    head = skel.joint_index("head")
    # Stature from segment lengths against the table fractions (rigs place their head joints differently).
    segs = [("l_hip", "l_knee"), ("r_hip", "r_knee"), ("l_knee", "l_ankle"), ("r_knee", "r_ankle"),
            ("l_shoulder", "l_elbow"), ("r_shoulder", "r_elbow"), ("l_elbow", "l_wrist"), ("r_elbow", "r_wrist"),
            ("pelvis", "neck")]  # fmt: skip
    rest = skel.rest_joint_positions()
    mocap_len = sum(np.nanmedian(np.linalg.norm(joints[:, skel.joint_index(b)] - joints[:, skel.joint_index(a)],
                                                axis=-1)) for a, b in segs)  # fmt: skip
    table_len = sum(np.linalg.norm(rest[skel.joint_index(b)] - rest[skel.joint_index(a)]) for a, b in segs)
    stature = float(mocap_len / table_len)

    up = np.array([0.0, 0.0, 1.0])

    sites = np.full((F, skel.site_count, 3), np.nan)
    for s, name in enumerate(skel.site_names):
        if name in skel.joint_names and not np.isnan(joints[0, skel.joint_index(name), 0]):
            sites[:, s] = joints[:, skel.joint_index(name)]
    # Rigs put their head joint anywhere between the upper neck and the skull's centre, and their joint frames
    # follow no common convention. The face is placed anatomically from joint positions alone: at wtrack's
    # head-joint height above the neck along the rig's neck→head direction (ear level), in a head frame whose
    # left comes from the shoulders. The truth "head" joint is that same point.
    neck = joints[:, skel.joint_index("neck")]
    d = joints[:, head] - neck
    d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
    ear_level = neck + d * np.linalg.norm(skel.bone_fraction[head]) * stature
    joints[:, head] = ear_level
    sites[:, skel.site_index("head")] = ear_level
    head_frame = _basis(joints[:, ls] - joints[:, rs], d)  # columns: left, up, forward
    for name in FACE_SITES:
        s = skel.site_index(name)
        off = _site_offset_from(skel, name, "head") * stature
        sites[:, s] = ear_level + np.einsum("fab,b->fa", head_frame, off)
    rest = skel.rest_joint_positions()
    for name, side in FOOT_SITES.items():
        s = skel.site_index(name)
        ankle = joints[:, skel.joint_index(f"{side}_ankle")]
        toe = joints[:, skel.joint_index(f"{side}_toe")]
        # The foot frame maps wtrack's rest foot (left, ankle→ball, their normal) onto the clip's.
        d0 = rest[skel.joint_index(f"{side}_toe")] - rest[skel.joint_index(f"{side}_ankle")]
        e = _basis(np.array([1.0, 0.0, 0.0]), d0 / np.linalg.norm(d0))
        d = toe - ankle
        d /= np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
        left = np.cross(np.broadcast_to(up, d.shape), d)
        left /= np.maximum(np.linalg.norm(left, axis=-1, keepdims=True), 1e-9)
        c = _basis(left, d)
        frame = np.einsum("fab,cb->fac", c, e)
        off = _site_offset_from(skel, name, f"{side}_ankle") * stature
        sites[:, s] = ankle + np.einsum("fab,b->fa", frame, off)
    return MocapClip(Path(path).stem, fps, joints, sites, stature, unit)


def _site_offset_from(skel: Skeleton, site: str, joint: str) -> np.ndarray:
    """Rest offset [fractions of size] of a site from a joint, in the body frame."""
    return skel.rest_site_positions()[skel.site_index(site)] - skel.rest_joint_positions()[skel.joint_index(joint)]


def _basis(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frame [..., 3, 3] with columns a, b ⟂ a (b's direction kept), a × b (Gram–Schmidt from b)."""
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    a = a - np.sum(a * b, axis=-1, keepdims=True) * b
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    return np.stack([a, b, np.cross(a, b)], axis=-1)
