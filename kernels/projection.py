"""Pinhole projection of the keypoints (sites) of every active person, and its Jacobian.

Lens distortion is removed from the 2D input before fitting, so the model side is a pure pinhole. This module
holds the one projection of the project: ``wtrack.Camera.project`` uses the same depth clamp.
"""

from __future__ import annotations

import warp as wp

from .types import Data, Kinematics, Model, ModelArrays, PersonInputs

wp.set_module_options({"enable_backward": False})

DEPTH_MIN = 1.0e-3
"""Depth [m] below which points are clamped onto a plane just in front of the camera (no division by ~0)."""
_DEPTH_MIN = wp.constant(DEPTH_MIN)


@wp.func
def project_point(x: wp.vec3, cam: wp.vec4) -> wp.vec2:
    """Pinhole projection [px] of a camera-frame point x [m]; cam = (fx, fy, cx, cy)."""
    z = wp.max(x[2], _DEPTH_MIN)
    return wp.vec2(cam[0] * x[0] / z + cam[2], cam[1] * x[1] / z + cam[3])


@wp.func
def project_jacobian_u(x: wp.vec3, cam: wp.vec4) -> wp.vec3:
    """Row d(u)/d(x) of the projection Jacobian [px/m] (zero where the depth is clamped)."""
    if x[2] < _DEPTH_MIN:
        return wp.vec3(0.0)
    z = x[2]
    return wp.vec3(cam[0] / z, 0.0, -cam[0] * x[0] / (z * z))


@wp.func
def project_jacobian_v(x: wp.vec3, cam: wp.vec4) -> wp.vec3:
    """Row d(v)/d(x) of the projection Jacobian [px/m] (zero where the depth is clamped)."""
    if x[2] < _DEPTH_MIN:
        return wp.vec3(0.0)
    z = x[2]
    return wp.vec3(0.0, cam[1] / z, -cam[1] * x[1] / (z * z))


@wp.func
def keypoint_world(p: int, k: int, model: ModelArrays, inputs_in: PersonInputs, kin_in: Kinematics) -> wp.vec3:
    """Camera-frame position [m] of keypoint k of person p: a point fixed in its joint's frame."""
    j = model.kp_joint[k]
    return kin_in.joint_pos[p, j] + wp.quat_rotate(kin_in.joint_rot[p, j], inputs_in.kp_offset[p, k])


@wp.kernel
def _project(model: ModelArrays, inputs_in: PersonInputs, kin_in: Kinematics, kp_px_out: wp.array2d(dtype=wp.vec2)):
    p, k = wp.tid()
    if inputs_in.active[p] == 0:
        return
    kp_px_out[p, k] = project_point(keypoint_world(p, k, model, inputs_in, kin_in), inputs_in.camera[p])


def project_keypoints(model: Model, data: Data) -> None:
    """Project every active person's keypoints from ``data.kin`` into ``data.kp_px`` [px]."""
    wp.launch(
        _project,
        dim=(data.person_capacity, model.keypoint_count),
        inputs=[model.arrays, data.inputs, data.kin],
        outputs=[data.kp_px],
        device=data.device,
    )
