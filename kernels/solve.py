"""Batched per-frame solvers of Eq. 1, one thread per person, every iteration inside one launch.

Maximising E_FIT is minimising the Welsch loss Σ w·(1 − exp(−r²/σ²)), so both solvers minimise
F = Σ_k w_k(1 − exp(−r_k²/σ²)) + w_L·E_L + w_A·E_A  (= Σ_k w_k − E)
with the IRLS weights ω_k = w_k/σ²·exp(−r_k²/σ²) turning the fit term into weighted least squares:

* ``solve_lm``: Gauss–Newton / Levenberg–Marquardt on the normal equations (H + λ·diag H) δ = −g, Cholesky per
  person, steps accepted only when F falls (otherwise λ grows and the stored system is re-solved).
* ``solve_gradient_ascent``: the paper's gradient ascent on E, with a Jacobi (diagonal) preconditioner so that
  metres and radians share one step size.

σ is annealed from ``data.sigma_start`` to ``data.sigma`` over the first half of the iterations (graduated
non-convexity): a wide Gaussian first pulls limbs that start far from their keypoints.
"""

from __future__ import annotations

import warp as wp

from .energy import limit_violation
from .fk import fk_person
from .jacobian import bone_world, point_dof_derivative
from .math import project_jacobian_u, project_jacobian_v, project_point
from .projection import keypoint_world
from .types import DOF_SCALE, DOF_TRANSLATION, Data, Model, SolveParams

MAX_STEP_ROT = wp.constant(0.6)
"""Largest change of a rotation DOF in one LM step [rad]."""
MAX_STEP_TRANS = wp.constant(0.5)
"""Largest change of a root translation in one LM step [m]."""
MAX_STEP_SCALE = wp.constant(0.05)
"""Largest change of a segment scale in one LM step."""
# Forward-only: the solver is never differentiated, which halves the compile time.
wp.set_module_options({"enable_backward": False})

DAMPING_ABS = wp.constant(1.0e-4)
"""Absolute diagonal damping: keeps unobserved DOFs (no keypoint below them) still and the factorisation defined."""


@wp.func
def projected_step(d: int, best: float, step: float, dof_kind: wp.array[int], lower: float, upper: float) -> float:
    """The LM update of DOF d: a capped step from the best pose, then back into the joint limits.

    Redundant DOFs (clavicle twist and shoulder flexion move the arm alike) otherwise take huge opposite steps
    along the near-null space.
    """
    cap = MAX_STEP_ROT
    if dof_kind[d] == DOF_TRANSLATION:
        cap = MAX_STEP_TRANS
    elif dof_kind[d] == DOF_SCALE:
        cap = MAX_STEP_SCALE
    return wp.clamp(best + wp.clamp(step, -cap, cap), lower, upper)


@wp.func
def prior_terms(
    theta: float, pred: float, lower: float, upper: float, smooth: float, prior: float, w_limit: float
) -> wp.vec2:
    """(diagonal of ½∇²F, ½∇F) of the limit, smoothness and pose-prior terms for one DOF.

    ``smooth`` is w_A·s_d of the person, ``prior`` is w_P·prior_d.
    """
    v = limit_violation(theta, lower, upper)
    h = smooth + prior
    if v != 0.0:
        h += w_limit
    return wp.vec2(h, smooth * (theta - pred) + w_limit * v + prior * theta)


@wp.func
def annealed_sigma(it: int, iterations: int, sigma_start: float, sigma_end: float) -> float:
    half = wp.max(iterations / 2, 1)
    a = wp.min(float(it) / float(half), 1.0)
    return sigma_start * wp.pow(sigma_end / sigma_start, a)


@wp.func
def person_residuals(
    p: int,
    w_limit: float,
    w_pose: float,
    # Model:
    dof_lower: wp.array[float],
    dof_upper: wp.array[float],
    dof_smooth: wp.array[float],
    dof_prior: wp.array[float],
    kp_joint: wp.array[int],
    # Data in:
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    obs_px: wp.array2d[wp.vec2],
    smooth_w: wp.array[float],
    dof: wp.array2d[float],
    dof_pred: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    # Data out:
    r2_out: wp.array2d[float],
) -> float:
    """Squared reprojection errors [px²] into r2_out[p]; returns the σ-independent w_L·E_L + w_A·E_A + w_P·E_P."""
    cam = camera[p]
    for k in range(kp_joint.shape[0]):
        x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
        r = project_point(x, cam) - obs_px[p, k]
        r2_out[p, k] = wp.dot(r, r)
    prior = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    sw = smooth_w[p]
    for d in range(dof.shape[1]):
        v = limit_violation(dof[p, d], dof_lower[d], dof_upper[d])
        delta = dof[p, d] - dof_pred[p, d]
        theta = dof[p, d]
        prior += w_limit * v * v + sw * dof_smooth[d] * delta * delta + w_pose * dof_prior[d] * theta * theta
    return prior


@wp.func
def data_cost(p: int, sigma_p: float, obs_w: wp.array2d[float], r2: wp.array2d[float]) -> float:
    """Σ_k w_k (1 − exp(−r_k²/σ²)): the Welsch form of −E_FIT (up to the constant Σ w)."""
    f = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    s2 = sigma_p * sigma_p
    for k in range(obs_w.shape[1]):
        w = obs_w[p, k]
        if w > 0.0:
            f += w * (1.0 - wp.exp(-r2[p, k] / s2))
    return f


@wp.func
def build_normal_equations(
    p: int,
    sigma_p: float,
    w_limit: float,
    w_pose: float,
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
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    obs_px: wp.array2d[wp.vec2],
    obs_w: wp.array2d[float],
    smooth_w: wp.array[float],
    dof: wp.array2d[float],
    dof_pred: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    # Data out (lower triangle of H, and g = ½∇F):
    hess: wp.array3d[float],
    grad: wp.array2d[float],
    jac_idx: wp.array2d[int],
    jac_row: wp.array2d[wp.vec2],
):
    D = dof.shape[1]
    for a in range(D):
        grad[p, a] = 0.0
        for b in range(a + 1):
            hess[p, a, b] = 0.0
    s2 = sigma_p * sigma_p
    cam = camera[p]
    for k in range(kp_joint.shape[0]):
        w = obs_w[p, k]
        if w > 0.0:
            x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
            r = project_point(x, cam) - obs_px[p, k]
            omega = w / s2 * wp.exp(-wp.dot(r, r) / s2)
            ju = project_jacobian_u(x, cam)
            jv = project_jacobian_v(x, cam)
            # Only the DOFs on the keypoint's chain to the root have non-zero columns: gather them, then the
            # rank-2 update touches n² entries instead of D².
            n = int(0)  # noqa: UP018 (a dynamic Warp variable)
            j = kp_joint[k]
            while j >= 0:
                start = joint_dof_start[j]
                for i in range(joint_dof_count[j]):
                    d = start + i
                    dx = point_dof_derivative(d, x, dof_kind, dof_axis_w[p, d], dof_pivot_w[p, d])
                    jac_idx[p, n] = d
                    jac_row[p, n] = wp.vec2(wp.dot(ju, dx), wp.dot(jv, dx))
                    n += 1
                sd = joint_scale_dof[j]
                if sd >= 0:
                    # A scale shared by several bones of this chain appears once per bone; the rank-2 update
                    # below sums the entries, which adds their columns.
                    bw = bone_world(p, j, sd, joint_parent, dof, joint_pos)
                    jac_idx[p, n] = sd
                    jac_row[p, n] = wp.vec2(wp.dot(ju, bw), wp.dot(jv, bw))
                    n += 1
                j = joint_parent[j]
            for a in range(n):
                da = jac_idx[p, a]
                ra = jac_row[p, a]
                grad[p, da] = grad[p, da] + omega * wp.dot(ra, r)
                for b in range(n):
                    db = jac_idx[p, b]
                    if db <= da:
                        hess[p, da, db] = hess[p, da, db] + omega * wp.dot(ra, jac_row[p, b])
    sw = smooth_w[p]
    for d in range(D):
        hg = prior_terms(dof[p, d], dof_pred[p, d], dof_lower[d], dof_upper[d], sw * dof_smooth[d],
                         w_pose * dof_prior[d], w_limit)  # fmt: skip
        hess[p, d, d] = hess[p, d, d] + hg[0]
        grad[p, d] = grad[p, d] + hg[1]


@wp.func
def solve_damped(
    p: int,
    lam: float,
    hess: wp.array3d[float],
    grad: wp.array2d[float],
    chol: wp.array3d[float],
    step: wp.array2d[float],
):
    """step = −(H + λ·diag H + ε·I)⁻¹ g by a Cholesky factorisation of person p's system (lower triangle of H)."""
    D = grad.shape[1]
    for i in range(D):
        for j in range(i + 1):
            s = hess[p, i, j]
            if i == j:
                s = s * (1.0 + lam) + DAMPING_ABS
            for k in range(j):
                s -= chol[p, i, k] * chol[p, j, k]
            if i == j:
                chol[p, i, i] = wp.sqrt(wp.max(s, 1.0e-12))
            else:
                chol[p, i, j] = s / chol[p, j, j]
    for i in range(D):
        s = -grad[p, i]
        for k in range(i):
            s -= chol[p, i, k] * step[p, k]
        step[p, i] = s / chol[p, i, i]
    for ii in range(D):
        i = D - 1 - ii
        s = step[p, i]
        for k in range(i + 1, D):
            s -= chol[p, k, i] * step[p, k]
        step[p, i] = s / chol[p, i, i]


@wp.func
def finish_person(
    p: int,
    f: float,
    kp_joint: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    obs_w: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    kp_px_out: wp.array2d[wp.vec2],
    energy_out: wp.array[float],
):
    """Reprojected keypoints and E = Σw − F at the final pose (FK already evaluated there)."""
    wsum = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for k in range(kp_joint.shape[0]):
        x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
        kp_px_out[p, k] = project_point(x, camera[p])
        wsum += wp.max(obs_w[p, k], 0.0)
    energy_out[p] = wsum - f


@wp.kernel
def _solve(
    use_lm: int,
    iterations: int,
    w_limit: float,
    w_pose: float,
    lm_lambda: float,
    ga_step: float,
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_kind: wp.array[int],
    dof_axis: wp.array[wp.vec3],
    dof_lower: wp.array[float],
    dof_upper: wp.array[float],
    dof_smooth: wp.array[float],
    dof_prior: wp.array[float],
    kp_joint: wp.array[int],
    # Data in:
    active: wp.array[int],
    bone_offset: wp.array2d[wp.vec3],
    kp_offset: wp.array2d[wp.vec3],
    root_base: wp.array[wp.quat],
    camera: wp.array[wp.vec4],
    obs_px: wp.array2d[wp.vec2],
    obs_w: wp.array2d[float],
    sigma: wp.array[float],
    sigma_start: wp.array[float],
    smooth_w: wp.array[float],
    dof_pred: wp.array2d[float],
    # Data in/out:
    dof: wp.array2d[float],
    # Scratch:
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    hess: wp.array3d[float],
    chol: wp.array3d[float],
    grad: wp.array2d[float],
    best: wp.array2d[float],
    step: wp.array2d[float],
    jac_idx: wp.array2d[int],
    jac_row: wp.array2d[wp.vec2],
    kp_r2: wp.array2d[float],
    best_r2: wp.array2d[float],
    # Data out:
    joint_pos_out: wp.array2d[wp.vec3],
    joint_rot_out: wp.array2d[wp.quat],
    kp_px_out: wp.array2d[wp.vec2],
    energy_out: wp.array[float],
):
    p = wp.tid()
    if active[p] == 0:
        return
    D = dof.shape[1]
    lam = float(lm_lambda)  # noqa: UP018 (a dynamic Warp variable)
    prior_best = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    f_best = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for it in range(iterations + 1):
        s = annealed_sigma(it, iterations, sigma_start[p], sigma[p])
        fk_person(
            p, joint_parent, joint_dof_start, joint_dof_count, joint_scale_dof, dof_axis, bone_offset, root_base,
            dof, joint_pos_out, joint_rot_out, dof_axis_w, dof_pivot_w,
        )  # fmt: skip
        prior = person_residuals(
            p, w_limit, w_pose, dof_lower, dof_upper, dof_smooth, dof_prior, kp_joint, kp_offset, camera, obs_px,
            smooth_w, dof, dof_pred, joint_pos_out, joint_rot_out, kp_r2,
        )  # fmt: skip
        # A step is judged at the σ it was computed for; the best pose's residuals are kept, so its cost at
        # that σ is exact even while σ anneals.
        s_step = annealed_sigma(wp.max(it - 1, 0), iterations, sigma_start[p], sigma[p])
        f = data_cost(p, s_step, obs_w, kp_r2) + prior
        accept = it == 0 or use_lm == 0
        if not accept:
            accept = f < data_cost(p, s_step, obs_w, best_r2) + prior_best
        if accept:
            f_best = f
            prior_best = prior
            for d in range(D):
                best[p, d] = dof[p, d]
            for k in range(kp_r2.shape[1]):
                best_r2[p, k] = kp_r2[p, k]
            if it > 0:
                lam = wp.max(lam * 0.3, 1.0e-5)
        else:
            lam = lam * 5.0
        if it == iterations:
            break
        if accept:
            build_normal_equations(
                p, s, w_limit, w_pose, joint_parent, joint_dof_start, joint_dof_count, joint_scale_dof, dof_kind,
                dof_lower,
                dof_upper, dof_smooth, dof_prior, kp_joint, kp_offset, camera, obs_px, obs_w, smooth_w, dof, dof_pred,
                joint_pos_out, joint_rot_out, dof_axis_w, dof_pivot_w, hess, grad, jac_idx, jac_row,
            )  # fmt: skip
        if use_lm != 0:
            solve_damped(p, lam, hess, grad, chol, step)
            for d in range(D):
                dof[p, d] = projected_step(d, best[p, d], step[p, d], dof_kind, dof_lower[d], dof_upper[d])
        else:
            for d in range(D):
                theta = best[p, d] - ga_step * grad[p, d] / (hess[p, d, d] + DAMPING_ABS)
                if dof_kind[d] == DOF_SCALE:  # segment scales stay inside their bounds
                    theta = wp.clamp(theta, dof_lower[d], dof_upper[d])
                dof[p, d] = theta
    f_best = data_cost(p, sigma[p], obs_w, best_r2) + prior_best
    # Leave the best pose, with its FK, reprojection and energy.
    for d in range(D):
        dof[p, d] = best[p, d]
    fk_person(
        p, joint_parent, joint_dof_start, joint_dof_count, joint_scale_dof, dof_axis, bone_offset, root_base, dof,
        joint_pos_out, joint_rot_out, dof_axis_w, dof_pivot_w,
    )  # fmt: skip
    finish_person(p, f_best, kp_joint, kp_offset, camera, obs_w, joint_pos_out, joint_rot_out, kp_px_out, energy_out)


def _launch_solve(model: Model, data: Data, params: SolveParams, use_lm: bool) -> None:
    if params.iterations < 0:
        raise ValueError(f"iterations must be >= 0, got {params.iterations}")
    wp.launch(
        _solve,
        dim=data.person_capacity,
        inputs=[
            int(use_lm),
            int(params.iterations),
            float(params.w_limit),
            float(params.w_pose),
            float(params.lm_lambda),
            float(params.step),
            model.joint_parent,
            model.joint_dof_start,
            model.joint_dof_count,
            model.joint_scale_dof,
            model.dof_kind,
            model.dof_axis,
            model.dof_lower,
            model.dof_upper,
            model.dof_smooth,
            model.dof_prior,
            model.kp_joint,
            data.active,
            data.bone_offset,
            data.kp_offset,
            data.root_base,
            data.camera,
            data.obs_px,
            data.obs_w,
            data.sigma,
            data.sigma_start,
            data.smooth_w,
            data.dof_pred,
            data.dof,
            data.dof_axis_w,
            data.dof_pivot_w,
            data.hess,
            data.chol,
            data.grad,
            data.best,
            data.step,
            data.jac_idx,
            data.jac_row,
            data.kp_r2,
            data.best_r2,
        ],
        outputs=[data.joint_pos, data.joint_rot, data.kp_px, data.energy],
        device=data.active.device,
    )


def solve_lm(model: Model, data: Data, params: SolveParams) -> None:
    """Levenberg–Marquardt/IRLS solve of Eq. 1 for every active person, warm-started from ``data.dof``.

    Leaves the solution in ``data.dof``, its FK in ``data.joint_pos/joint_rot``, the reprojection in
    ``data.kp_px`` [px] and E in ``data.energy``.
    """
    _launch_solve(model, data, params, True)


def solve_gradient_ascent(model: Model, data: Data, params: SolveParams) -> None:
    """The paper's gradient ascent on Eq. 1 (Jacobi-preconditioned, fixed step); outputs as :func:`solve_lm`."""
    _launch_solve(model, data, params, False)
