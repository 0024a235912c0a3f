"""Placement of new tracks (paper §4.2): the root by Eq. 2–3, and the initial facing.

Everything is vectorised over the N new candidates of a frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import Camera
from .roles import LayoutRoles, group_mean


def root_from_torso(
    camera: Camera,
    px: np.ndarray,
    weight: np.ndarray,
    roles: LayoutRoles,
    size: np.ndarray,
    depth_fraction: float | None,
) -> np.ndarray:
    """Root positions [N, 3] in the camera frame by Eq. 2 (depth from the torso's pixel length) and Eq. 3.

    z = H_trs3D · f / H_trs2D with H_trs3D = depth_fraction · size (the skeleton's own torso when None), then the
    2D root (mid-hip) is back-projected at that depth.
    """
    up, _ = group_mean(px, weight, roles.upper)
    lo, _ = group_mean(px, weight, roles.lower)
    root2d, _ = group_mean(px, weight, roles.root)
    frac = roles.depth_length if depth_fraction is None else depth_fraction
    h2d = np.maximum(np.linalg.norm(up - lo, axis=1), 1.0)
    z = frac * size * camera.focal / h2d
    return camera.rays(root2d) * z[:, None]


def facing_bases(
    camera: Camera,
    root: np.ndarray,
    px: np.ndarray,
    weight: np.ndarray,
    roles: LayoutRoles,
    size: np.ndarray,
    yaw_steps: int = 16,
) -> np.ndarray:
    """Body→camera rotations (quaternions x, y, z, w), [N, 4], that stand each new object up and face it.

    Up is world up (or image up without extrinsics). The heading is the best of ``yaw_steps`` headings about up,
    scored by how well the rest pose placed at ``root`` reprojects onto the visible keypoints (a robust mean
    error). This resolves facing the camera from facing away (left and right swap sides in the image) and finds
    people seen side-on, where a left/right rule alone is blind. The paper starts every object at a zero pose.
    """
    N = root.shape[0]
    if N == 0:
        return np.zeros((0, 4))
    up = camera.up_cam
    toward = -root - (-root @ up)[:, None] * up[None]
    norm = np.linalg.norm(toward, axis=1)
    toward = np.where(norm[:, None] > 1e-9, toward / np.maximum(norm, 1e-12)[:, None], np.array([0.0, 0.0, -1.0]))
    side = np.cross(np.broadcast_to(up, toward.shape), toward)
    yaw = 2 * np.pi * np.arange(yaw_steps) / yaw_steps
    # forward(ψ) = cos ψ · toward + sin ψ · side, for every candidate and heading: [N, Y, 3]
    fwd = np.cos(yaw)[None, :, None] * toward[:, None] + np.sin(yaw)[None, :, None] * side[:, None]
    upb = np.broadcast_to(up, fwd.shape)
    left = np.cross(upb, fwd)
    R = np.stack([left, upb, fwd], axis=-1)  # [N, Y, 3, 3], columns body x, y, z
    rest = roles.rest_kp[None, None] * size[:, None, None, None]  # [N, 1, K, 3]
    x = root[:, None, None] + np.einsum("nyab,nykb->nyka", R, np.broadcast_to(rest, (N, yaw_steps) + rest.shape[2:]))
    proj = camera.project(x)
    err = np.linalg.norm(proj - px[:, None], axis=-1)  # [N, Y, K]
    scale = np.maximum(camera.focal * size / np.maximum(root[:, 2], 0.1), 1.0)[:, None, None]
    robust = np.minimum(err / scale, 0.25)
    w = weight[:, None]
    score = np.einsum("nyk,nyk->ny", np.broadcast_to(w, robust.shape), robust) / np.maximum(w.sum(-1), 1e-9)
    best = np.argmin(score, axis=1)
    return Rotation.from_matrix(R[np.arange(N), best]).as_quat()
