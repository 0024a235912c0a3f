"""The per-person energy of paper Eq. 1 and its gradient (analytic, and through ``wp.Tape``).

    E = E_FIT − w_L·E_L − w_A·E_A − w_P·E_P
    E_FIT = Σ_k w_k · exp(−‖Φ(f_k(θ)) − j_k‖² / σ²)            (Eq. 5; w_k the detector confidence)
    E_L   = Σ_d (max(0, θ_d − hi_d) + min(0, θ_d − lo_d))²      (joint limits) [rad²]
    E_A   = Σ_d s_d · (θ_d − θ̂_d)²                              (smoothness against the constant-velocity θ̂)
    E_P   = Σ_d prior_d · θ_d²                                   (a weak pull to the rest pose; not in the paper)

σ [px] is per person; w_A·(history present) is ``data.smooth_w``; s_d is ``model.dof_smooth``.
"""

from __future__ import annotations

import warp as wp

from .fk import forward_kinematics
from .jacobian import bone_world, point_dof_derivative
from .math import project_jacobian_u, project_jacobian_v, project_point
from .projection import keypoint_world, project_keypoints
from .types import Data, Model


@wp.func
def limit_violation(theta: float, lo: float, hi: float) -> float:
    """Signed distance [rad] outside [lo, hi], 0 inside."""
    return wp.max(theta - hi, 0.0) + wp.min(theta - lo, 0.0)


@wp.kernel
def _energy_zero(active: wp.array[int], energy_out: wp.array[float]):
    p = wp.tid()
    if active[p] != 0:
        energy_out[p] = 0.0


@wp.kernel
def _energy_terms(
    # Model:
    dof_lower: wp.array[float],
    dof_upper: wp.array[float],
    dof_smooth: wp.array[float],
    dof_prior: wp.array[float],
    # Data in:
    active: wp.array[int],
    obs_px: wp.array2d[wp.vec2],
    obs_w: wp.array2d[float],
    sigma: wp.array[float],
    smooth_w: wp.array[float],
    kp_px: wp.array2d[wp.vec2],
    dof: wp.array2d[float],
    dof_pred: wp.array2d[float],
    w_limit: float,
    w_pose: float,
    # Data out:
    energy_out: wp.array[float],
):
    # One thread per (person, term): keypoints first, then DOFs. Atomic sums keep the tape free of loop-carried state.
    p, t = wp.tid()
    if active[p] == 0:
        return
    K = obs_w.shape[1]
    if t < K:
        r = kp_px[p, t] - obs_px[p, t]
        s = sigma[p]
        wp.atomic_add(energy_out, p, obs_w[p, t] * wp.exp(-wp.dot(r, r) / (s * s)))
    else:
        d = t - K
        v = limit_violation(dof[p, d], dof_lower[d], dof_upper[d])
        delta = dof[p, d] - dof_pred[p, d]
        theta = dof[p, d]
        e = -w_limit * v * v - smooth_w[p] * dof_smooth[d] * delta * delta - w_pose * dof_prior[d] * theta * theta
        wp.atomic_add(energy_out, p, e)


def _launch_energy_terms(model: Model, data: Data, w_limit: float, w_pose: float) -> None:
    dev = data.active.device
    wp.launch(_energy_zero, dim=data.person_capacity, inputs=[data.active], outputs=[data.energy], device=dev)
    wp.launch(
        _energy_terms,
        dim=(data.person_capacity, model.keypoint_count + model.dof_count),
        inputs=[
            model.dof_lower,
            model.dof_upper,
            model.dof_smooth,
            model.dof_prior,
            data.active,
            data.obs_px,
            data.obs_w,
            data.sigma,
            data.smooth_w,
            data.kp_px,
            data.dof,
            data.dof_pred,
            float(w_limit),
            float(w_pose),
        ],
        outputs=[data.energy],
        device=dev,
    )


def energy(model: Model, data: Data, w_limit: float, w_pose: float = 0.0) -> None:
    """E of Eq. 1 at ``data.dof`` for every active person into ``data.energy`` (runs FK and projection)."""
    forward_kinematics(model, data)
    project_keypoints(model, data)
    _launch_energy_terms(model, data, w_limit, w_pose)


def energy_gradient_tape(model: Model, data: Data, w_limit: float, grad_out: wp.array, w_pose: float = 0.0) -> None:
    """dE/dθ [P, D] by reverse-mode automatic differentiation of FK → projection → energy (``wp.Tape``).

    ``data`` must be allocated with ``requires_grad=True``.
    """
    if not data.dof.requires_grad:
        raise ValueError("energy_gradient_tape needs Data allocated with requires_grad=True")
    tape = wp.Tape()
    with tape:
        energy(model, data, w_limit, w_pose)
    tape.backward(grads={data.energy: wp.ones_like(data.energy)})
    wp.copy(grad_out, data.dof.grad)
    tape.zero()


@wp.kernel
def _energy_gradient(
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_kind: wp.array[int],
    dof_lower: wp.array[float],
    dof_upper: wp.array[float],
    dof_smooth: wp.array[float],
    dof_prior: wp.array[float],
    kp_joint: wp.array[int],
    # Data in:
    active: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    obs_px: wp.array2d[wp.vec2],
    obs_w: wp.array2d[float],
    sigma: wp.array[float],
    smooth_w: wp.array[float],
    dof: wp.array2d[float],
    dof_pred: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    w_limit: float,
    w_pose: float,
    # Data out:
    grad_out: wp.array2d[float],
):
    p = wp.tid()
    if active[p] == 0:
        return
    for d in range(dof.shape[1]):
        v = limit_violation(dof[p, d], dof_lower[d], dof_upper[d])
        delta = dof[p, d] - dof_pred[p, d]
        prior = 2.0 * w_pose * dof_prior[d] * dof[p, d]
        grad_out[p, d] = -2.0 * w_limit * v - 2.0 * smooth_w[p] * dof_smooth[d] * delta - prior
    s2 = sigma[p] * sigma[p]
    cam = camera[p]
    for k in range(kp_joint.shape[0]):
        w = obs_w[p, k]
        if w > 0.0:
            x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
            r = project_point(x, cam) - obs_px[p, k]
            # dE_k/du = w·exp(−r²/σ²)·(−2r/σ²)
            de = r * (-2.0 * w * wp.exp(-wp.dot(r, r) / s2) / s2)
            ju = project_jacobian_u(x, cam)
            jv = project_jacobian_v(x, cam)
            j = kp_joint[k]
            while j >= 0:
                start = joint_dof_start[j]
                for i in range(joint_dof_count[j]):
                    d = start + i
                    dx = point_dof_derivative(d, x, dof_kind, dof_axis_w[p, d], dof_pivot_w[p, d])
                    grad_out[p, d] = grad_out[p, d] + de[0] * wp.dot(ju, dx) + de[1] * wp.dot(jv, dx)
                sd = joint_scale_dof[j]
                if sd >= 0:
                    bw = bone_world(p, j, sd, joint_parent, dof, joint_pos)
                    grad_out[p, sd] = grad_out[p, sd] + de[0] * wp.dot(ju, bw) + de[1] * wp.dot(jv, bw)
                j = joint_parent[j]


def energy_gradient(model: Model, data: Data, w_limit: float, grad_out: wp.array, w_pose: float = 0.0) -> None:
    """dE/dθ [P, D] from the analytic Jacobian (runs FK first)."""
    forward_kinematics(model, data)
    wp.launch(
        _energy_gradient,
        dim=data.person_capacity,
        inputs=[
            model.joint_parent,
            model.joint_dof_start,
            model.joint_dof_count,
            model.joint_scale_dof,
            model.dof_kind,
            model.dof_lower,
            model.dof_upper,
            model.dof_smooth,
            model.dof_prior,
            model.kp_joint,
            data.active,
            data.kp_offset,
            data.camera,
            data.obs_px,
            data.obs_w,
            data.sigma,
            data.smooth_w,
            data.dof,
            data.dof_pred,
            data.joint_pos,
            data.joint_rot,
            data.dof_axis_w,
            data.dof_pivot_w,
            float(w_limit),
            float(w_pose),
        ],
        outputs=[grad_out],
        device=data.active.device,
    )
