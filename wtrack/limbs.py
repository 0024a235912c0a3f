"""Limb poses mirrored in depth: the other solutions of one camera's view of a limb.

A segment seen by one camera is fixed up to the sign of its component along the viewing ray: an upper arm pointing
toward the camera and one pointing away, at the same angle, project alike (exactly under weak perspective, nearly
under full perspective). The solve is local, so a limb that took the wrong sign stays on it — at zero detector
noise 20-50% of the evaluation's person-frames have some arm or leg segment flipped in depth, and they carry a
third to two thirds of the error. This module builds, for each limb, the mirrored alternatives a solve can start
from: the upper segment mirrored, the lower one mirrored (a twist about the upper), and both.

A limb is a chain (ball joint j, hinge joint c, its child g): shoulder-elbow-wrist, hip-knee-ankle for the human
skeleton, and whatever has that shape in another skeleton file.
"""

from __future__ import annotations

import numpy as np

from .skeleton import Skeleton, axis_angle_to_matrix

MIN_SEGMENT = 0.1
"""Limbs whose upper segment is shorter than this fraction of the skeleton's rest extent are left out: a foot's
sign in depth moves its keypoints' 3D positions by a few centimetres."""


def limb_chains(skeleton: Skeleton) -> list[tuple[int, int, int]]:
    """(ball joint, hinge child, that child's child) joint indices of every limb of ``skeleton``, where the ball
    joint's three rotations are about the coordinate axes (so a rotation matrix converts back to its angles) and
    the upper segment is at least MIN_SEGMENT of the rest extent."""
    rest = skeleton.rest_joint_positions(1.0)
    extent = skeleton.rest_extent()
    children: dict[int, list[int]] = {}
    for j, p in enumerate(skeleton.joint_parent):
        children.setdefault(int(p), []).append(j)
    out = []
    for j, kind in enumerate(skeleton.joint_dof_type):
        if kind != "ball" or _euler_order(skeleton, j) is None:
            continue
        for c in children.get(j, []):
            long = np.linalg.norm(rest[c] - rest[j]) >= MIN_SEGMENT * extent
            if skeleton.joint_dof_type[c] == "hinge" and children.get(c) and long:
                out.append((j, c, children[c][0]))
    return out


def _euler_order(skeleton: Skeleton, j: int) -> str | None:
    """The joint's rotations as an intrinsic Euler sequence ('XZY': about x, then the new z, then y), or None."""
    s, n = int(skeleton.joint_dof_start[j]), int(skeleton.joint_dof_count[j])
    order = ""
    for d in range(s, s + n):
        axis = np.abs(skeleton.dof_axis[d])
        if abs(axis.max() - 1.0) > 1e-9:
            return None
        order += "XYZ"[int(axis.argmax())]
    return order if sorted(order) == ["X", "Y", "Z"] and np.all(skeleton.dof_axis[s : s + n].sum(1) > 0) else None


def _rotation_onto(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations taking unit vectors ``a`` onto ``b`` [n, 3] → [n, 3, 3]."""
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    c = np.einsum("nd,nd->n", a, b)
    return _rodrigues(axis / np.maximum(s, 1e-12)[:, None], np.arctan2(s, c))


def _twist_onto(u: np.ndarray, f: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Rotations about unit axes ``u`` taking ``f`` as near ``target`` as a rotation about u can [n, 3] → [n, 3, 3]
    (the lower segment swings on a cone about the upper one)."""
    perp = f - np.einsum("nd,nd->n", f, u)[:, None] * u
    phi = np.arctan2(np.einsum("nd,nd->n", np.cross(u, f), target), np.einsum("nd,nd->n", perp, target))
    return _rodrigues(u, phi)


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations about unit ``axis`` [n, 3] by ``angle`` [n] [rad] → [n, 3, 3]."""
    k = np.zeros((len(axis), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k -= np.swapaxes(k, -1, -2)
    a = angle[:, None, None]
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k)


def _euler_matrix(order: str, angles: np.ndarray) -> np.ndarray:
    """R = R_a(α)·R_b(β)·R_c(γ) for the intrinsic sequence ``order`` (a permutation of "XYZ"), ``angles`` [n, 3]."""
    out = np.broadcast_to(np.eye(3), (len(angles), 3, 3))
    for axis, a in zip(order, angles.T, strict=True):
        out = out @ axis_angle_to_matrix(np.eye(3)["XYZ".index(axis)], a)
    return out


def _euler_angles(order: str, m: np.ndarray) -> np.ndarray:
    """The angles [n, 3] of :func:`_euler_matrix` for rotation matrices ``m`` [n, 3, 3] (β within ±90°)."""
    i, j, k = ("XYZ".index(a) for a in order)
    sign = 1.0 if (j - i) % 3 == 1 else -1.0  # an even permutation of x, y, z
    beta = np.arcsin(np.clip(sign * m[:, i, k], -1.0, 1.0))
    alpha = np.arctan2(-sign * m[:, j, k], m[:, k, k])
    gamma = np.arctan2(-sign * m[:, i, j], m[:, i, i])
    return np.stack([alpha, beta, gamma], axis=1)


def _mirror(v: np.ndarray, ray: np.ndarray) -> np.ndarray:
    """``v`` with its component along the unit ``ray`` negated [n, 3]."""
    return v - 2.0 * np.einsum("nd,nd->n", v, ray)[:, None] * ray


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _with_world_rotation(skeleton: Skeleton, dof: np.ndarray, j: int, order: str, world: np.ndarray,
                         parent_rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``dof`` [n, D] with joint j's angles (intrinsic Euler ``order``) set so its camera-frame rotation is ``world``
    [n, 3, 3], clipped to its limits (the solve that follows refines what the clip moved); and the rotation the
    clipped angles give [n, 3, 3]."""
    s, n = int(skeleton.joint_dof_start[j]), int(skeleton.joint_dof_count[j])
    local = np.swapaxes(parent_rot, -1, -2) @ world
    out = dof.copy()
    angles = np.clip(_euler_angles(order, local), skeleton.dof_lower[s : s + n], skeleton.dof_upper[s : s + n])
    out[:, s : s + n] = angles
    return out, parent_rot @ _euler_matrix(order, angles)


MIN_DEPTH = 0.15
"""A segment whose direction has less than this component along the viewing ray (8.6°) is nearly its own mirror:
no alternative is made of it."""


def mirrored_limbs(skeleton: Skeleton, dof: np.ndarray, size: np.ndarray, base: np.ndarray,
                   chains: list[tuple[int, int, int]]) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Per pose, three alternatives per limb: its upper segment mirrored in depth (the lower following), its lower
    segment mirrored (a twist about the upper), and both.

    Args:
        dof: poses [n, D] (root translation in the camera frame [m], angles [rad], segment scales).
        size: sizes [m], [n]; base: rest-pose rotations (x, y, z, w), [n, 4].
        chains: the limbs (:func:`limb_chains`).
    Returns:
        (alternatives [n, 3·len(chains), D]: for limb i, 3i (upper), 3i + 1 (lower), 3i + 2 (both); whether each
        moves its segments, [n, 3·len(chains)] bool: False where the segments it mirrors lie within MIN_DEPTH of
        the image plane, so that the alternative is nearly the pose itself.)
    """
    dof = np.asarray(dof, dtype=np.float64)
    n = len(dof)
    out = np.empty((n, 3 * len(chains), dof.shape[1]))
    deep = np.zeros((n, 3 * len(chains)), dtype=bool)
    pos, rot = skeleton.forward_kinematics(dof, size, base)
    for i, (j, c, g) in enumerate(chains):
        order = _euler_order(skeleton, j)
        par = int(skeleton.joint_parent[j])
        upper = _unit(pos[:, c] - pos[:, j])
        lower = _unit(pos[:, g] - pos[:, c])
        deep_u = np.abs(np.einsum("nd,nd->n", upper, _unit(pos[:, j]))) > MIN_DEPTH
        deep_l = np.abs(np.einsum("nd,nd->n", lower, _unit(pos[:, c]))) > MIN_DEPTH
        deep[:, 3 * i : 3 * i + 3] = np.stack([deep_u, deep_l, deep_u | deep_l], axis=1)
        turn = _rotation_onto(upper, _mirror(upper, _unit(pos[:, j])))
        flipped, r_j = _with_world_rotation(skeleton, dof, j, order, turn @ rot[:, j], rot[:, par])
        out[:, 3 * i] = flipped
        # The flipped limb without a second FK: everything below joint j turns rigidly with it.
        moved = r_j @ np.swapaxes(rot[:, j], -1, -2)
        p_c = pos[:, j] + np.einsum("nab,nb->na", moved, pos[:, c] - pos[:, j])
        p_g = pos[:, j] + np.einsum("nab,nb->na", moved, pos[:, g] - pos[:, j])
        for k, start, pc, pg, rj in ((1, dof, pos[:, c], pos[:, g], rot[:, j]), (2, flipped, p_c, p_g, r_j)):
            u, f = _unit(pc - pos[:, j]), _unit(pg - pc)
            twist = _twist_onto(u, f, _mirror(f, _unit(pc)))
            out[:, 3 * i + k] = _with_world_rotation(skeleton, start, j, order, twist @ rj, rot[:, par])[0]
    return out, deep
