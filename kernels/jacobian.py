"""Analytic Jacobian of the reprojection residuals with respect to every degree of freedom.

For a rotation DOF with camera-frame axis a and pivot c, a point x below it moves as dx/dθ = a × (x − c); for a
root translation, dx/dt = a; for a segment scale, every bone of the group on the point's chain adds its unit-scale
vector. The chain rule through the pinhole projection gives the 2 rows per keypoint.
"""

from __future__ import annotations

import warp as wp

from .math import project_jacobian_u, project_jacobian_v
from .projection import keypoint_world
from .types import DOF_TRANSLATION, Data, Model

wp.set_module_options({"enable_backward": False})  # never differentiated


@wp.func
def point_dof_derivative(d: int, x: wp.vec3, dof_kind: wp.array[int], axis_w: wp.vec3, pivot_w: wp.vec3) -> wp.vec3:
    """dx/dθ_d [m/rad or m/m] of a camera-frame point x carried by (a descendant of) DOF d's joint."""
    if dof_kind[d] == DOF_TRANSLATION:
        return axis_w
    return wp.cross(axis_w, x - pivot_w)


@wp.func
def bone_world(
    p: int, j: int, sd: int, joint_parent: wp.array[int], dof: wp.array2d[float], joint_pos: wp.array2d[wp.vec3]
) -> wp.vec3:
    """d(joint j and everything below it)/d(scale θ_sd) [m]: the bone ending at j at unit scale, camera frame."""
    return (joint_pos[p, j] - joint_pos[p, joint_parent[j]]) / (1.0 + dof[p, sd])


@wp.func
def keypoint_rows(
    p: int,
    k: int,
    x: wp.vec3,
    ju: wp.vec3,
    jv: wp.vec3,
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_kind: wp.array[int],
    kp_joint: wp.array[int],
    # Data in:
    dof: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    # Data out:
    rows_out: wp.array3d[float],
):
    """Rows 2k and 2k+1 of person p's Jacobian: (ju, jv)·dx/dθ for every DOF (zero off the keypoint's chain).

    ju, jv are the projection's Jacobian rows at the keypoint x, already scaled as the caller needs.
    """
    for d in range(rows_out.shape[2]):
        rows_out[p, 2 * k, d] = 0.0
        rows_out[p, 2 * k + 1, d] = 0.0
    j = kp_joint[k]
    while j >= 0:
        start = joint_dof_start[j]
        for i in range(joint_dof_count[j]):
            d = start + i
            dx = point_dof_derivative(d, x, dof_kind, dof_axis_w[p, d], dof_pivot_w[p, d])
            rows_out[p, 2 * k, d] = wp.dot(ju, dx)
            rows_out[p, 2 * k + 1, d] = wp.dot(jv, dx)
        sd = joint_scale_dof[j]
        if sd >= 0:
            bw = bone_world(p, j, sd, joint_parent, dof, joint_pos)
            rows_out[p, 2 * k, sd] = rows_out[p, 2 * k, sd] + wp.dot(ju, bw)
            rows_out[p, 2 * k + 1, sd] = rows_out[p, 2 * k + 1, sd] + wp.dot(jv, bw)
        j = joint_parent[j]


@wp.kernel
def _residual_jacobian(
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_kind: wp.array[int],
    kp_joint: wp.array[int],
    # Data in:
    active: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    dof: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    # Data out:
    jac_out: wp.array3d[float],
):
    p, k = wp.tid()
    if active[p] == 0:
        return
    x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
    keypoint_rows(
        p, k, x, project_jacobian_u(x, camera[p]), project_jacobian_v(x, camera[p]), joint_parent, joint_dof_start,
        joint_dof_count, joint_scale_dof, dof_kind, kp_joint, dof, joint_pos, dof_axis_w, dof_pivot_w, jac_out,
    )  # fmt: skip


def residual_jacobian(model: Model, data: Data, jac_out: wp.array) -> None:
    """d(projected keypoint)/d(dof) [px per m or rad] into ``jac_out`` of shape [P, 2K, D].

    Rows 2k and 2k+1 are the u and v of keypoint k. Needs :func:`forward_kinematics` to have run on ``data``
    (it records the DOF axes and pivots).
    """
    P, K, D = data.person_capacity, model.keypoint_count, model.dof_count
    if tuple(jac_out.shape) != (P, 2 * K, D):
        raise ValueError(f"jac_out must have shape {(P, 2 * K, D)}, got {tuple(jac_out.shape)}")
    wp.launch(
        _residual_jacobian,
        dim=(P, K),
        inputs=[
            model.joint_parent,
            model.joint_dof_start,
            model.joint_dof_count,
            model.joint_scale_dof,
            model.dof_kind,
            model.kp_joint,
            data.active,
            data.kp_offset,
            data.camera,
            data.dof,
            data.joint_pos,
            data.joint_rot,
            data.dof_axis_w,
            data.dof_pivot_w,
        ],
        outputs=[jac_out],
        device=data.active.device,
    )
