"""Pinhole projection of the keypoints (sites) of every active person; distortion is removed from 2D input first."""

from __future__ import annotations

import warp as wp

from .math import project_point
from .types import Data, Model


@wp.func
def keypoint_world(
    p: int,
    k: int,
    kp_joint: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
) -> wp.vec3:
    """Camera-frame position [m] of keypoint k of person p: a point fixed in its joint's frame."""
    j = kp_joint[k]
    return joint_pos[p, j] + wp.quat_rotate(joint_rot[p, j], kp_offset[p, k])


@wp.kernel
def _project(
    # Model:
    kp_joint: wp.array[int],
    # Data in:
    active: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    # Data out:
    kp_px_out: wp.array2d[wp.vec2],
):
    p, k = wp.tid()
    if active[p] == 0:
        return
    x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
    kp_px_out[p, k] = project_point(x, camera[p])


def project_keypoints(model: Model, data: Data) -> None:
    """Project every active person's keypoints from ``data.joint_pos/joint_rot`` into ``data.kp_px`` [px]."""
    wp.launch(
        _project,
        dim=(data.person_capacity, model.keypoint_count),
        inputs=[model.kp_joint, data.active, data.kp_offset, data.camera, data.joint_pos, data.joint_rot],
        outputs=[data.kp_px],
        device=data.active.device,
    )
