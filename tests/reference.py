"""Plain NumPy reference implementations used by the tests (independent of the Warp kernels)."""

from __future__ import annotations

import numpy as np


def axis_angle_matrix(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues rotation matrix, shape [3, 3]."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion in (x, y, z, w) order."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def fk(skel, dof: np.ndarray, bone_offset: np.ndarray, root_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions [J, 3] and rotation matrices [J, 3, 3] of one person, camera frame."""
    J = skel.joint_count
    pos = np.zeros((J, 3))
    rot = np.zeros((J, 3, 3))
    for j in range(J):
        par = skel.joint_parent[j]
        start, count = skel.joint_dof_start[j], skel.joint_dof_count[j]
        if par < 0:
            r = quat_matrix(root_base)
            x = dof[0:3].astype(np.float64)
            start, count = start + 3, count - 3
        else:
            r = rot[par]
            sd = skel.joint_scale_dof[j]
            x = pos[par] + r @ (bone_offset[j] * (1.0 + (dof[sd] if sd >= 0 else 0.0)))
        for d in range(start, start + count):  # rotations only: scale DOFs live at the end
            r = r @ axis_angle_matrix(skel.dof_axis[d], dof[d])
        pos[j], rot[j] = x, r
    return pos, rot


def keypoints(skel, layout, dof, bone_offset, kp_offset, root_base) -> np.ndarray:
    """Camera-frame keypoints [K, 3] of one person."""
    pos, rot = fk(skel, dof, bone_offset, root_base)
    kj = skel.site_joint[skel.layout_sites(layout)]
    return pos[kj] + np.einsum("kab,kb->ka", rot[kj], kp_offset)
