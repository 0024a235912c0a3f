"""Analytic Jacobian of the reprojected keypoints with respect to every degree of freedom.

For a rotation DOF with camera-frame axis a and pivot c, a point x below it moves as dx/dθ = a × (x − c); for a
root translation, dx/dt = a; for a segment scale, every bone of the group on the point's chain adds its unit-scale
vector. The chain rule through the pinhole projection gives the 2 rows per keypoint. Which DOFs move a keypoint is
the model's chain table (``kp_chain_dof``), so the walk up the tree is written once, here.
"""

from __future__ import annotations

import warp as wp

from .projection import keypoint_world, project_jacobian_u, project_jacobian_v
from .types import DOF_SCALE, DOF_TRANSLATION, Data, Kinematics, Model, ModelArrays, PersonInputs

wp.set_module_options({"enable_backward": False})


@wp.func
def chain_derivative(p: int, k: int, i: int, x: wp.vec3, model: ModelArrays, dof_in: wp.array2d(dtype=float),
                     kin_in: Kinematics) -> wp.vec3:  # fmt: skip
    """dx/dθ_d [m/rad, m/m] of keypoint k's camera-frame position x for entry i of its chain (d = kp_chain_dof)."""
    d = model.kp_chain_dof[k, i]
    kind = model.dof_kind[d]
    if kind == DOF_SCALE:
        # The bone ending at the entry's joint, at unit scale: it and everything below it grow with the scale.
        j = model.kp_chain_joint[k, i]
        return (kin_in.joint_pos[p, j] - kin_in.joint_pos[p, model.joint_parent[j]]) / (1.0 + dof_in[p, d])
    if kind == DOF_TRANSLATION:
        return kin_in.dof_axis[p, d]
    return wp.cross(kin_in.dof_axis[p, d], x - kin_in.dof_pivot[p, d])


@wp.func
def keypoint_rows(p: int, k: int, x: wp.vec3, ju: wp.vec3, jv: wp.vec3, jf: wp.vec3, row_f: int,
                  model: ModelArrays, dof_in: wp.array2d(dtype=float), kin_in: Kinematics,
                  rows_out: wp.array3d(dtype=float)):  # fmt: skip
    """Dense rows 2k, 2k+1 of person p's Jacobian, (ju, jv)·dx/dθ for every DOF, zero off the keypoint's chain;
    and, when ``row_f`` ≥ 0, row ``row_f`` = jf·dx/dθ (a floor-contact residual of the same point).

    ju, jv, jf are the residuals' gradients with respect to the keypoint x, already scaled as the caller needs.
    """
    for d in range(rows_out.shape[2]):
        rows_out[p, 2 * k, d] = 0.0
        rows_out[p, 2 * k + 1, d] = 0.0
        if row_f >= 0:
            rows_out[p, row_f, d] = 0.0
    for i in range(model.kp_chain_dof.shape[1]):
        d = model.kp_chain_dof[k, i]
        if d < 0:
            break
        dx = chain_derivative(p, k, i, x, model, dof_in, kin_in)
        rows_out[p, 2 * k, d] = rows_out[p, 2 * k, d] + wp.dot(ju, dx)
        rows_out[p, 2 * k + 1, d] = rows_out[p, 2 * k + 1, d] + wp.dot(jv, dx)
        if row_f >= 0:
            rows_out[p, row_f, d] = rows_out[p, row_f, d] + wp.dot(jf, dx)


@wp.kernel
def _residual_jacobian(model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float),
                       kin_in: Kinematics, jac_out: wp.array3d(dtype=float)):  # fmt: skip
    p, k = wp.tid()
    if inputs_in.active[p] == 0:
        return
    x = keypoint_world(p, k, model, inputs_in, kin_in)
    cam = inputs_in.camera[p]
    ju, jv = project_jacobian_u(x, cam), project_jacobian_v(x, cam)
    keypoint_rows(p, k, x, ju, jv, wp.vec3(0.0), -1, model, dof_in, kin_in, jac_out)


def residual_jacobian(model: Model, data: Data, jac_out: wp.array) -> None:
    """d(projected keypoint)/d(dof) [px per m or rad] into ``jac_out`` of shape [P, 2K, D].

    Rows 2k and 2k+1 are the u and v of keypoint k. Needs :func:`forward_kinematics` to have run on ``data``.
    """
    P, K, D = data.person_capacity, model.keypoint_count, model.dof_count
    if tuple(jac_out.shape) != (P, 2 * K, D):
        raise ValueError(f"jac_out must have shape {(P, 2 * K, D)}, got {tuple(jac_out.shape)}")
    wp.launch(
        _residual_jacobian,
        dim=(P, K),
        inputs=[model.arrays, data.inputs, data.dof, data.kin],
        outputs=[jac_out],
        device=data.device,
    )
