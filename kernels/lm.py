"""The iteration shared by every solver implementation: evaluate the pose, accept or reject the step, damp, finish.

An iteration ``it`` (0 ≤ it ≤ iterations) applies the previous step from the best pose, evaluates the cost F of
:mod:`.energy` at the σ the step was computed for, accepts the step when F fell (Levenberg–Marquardt; gradient
ascent accepts every step) and adapts the damping λ within [LAMBDA_MIN, LAMBDA_MAX]. The implementations differ
only in how they linearise and solve for the next step (one thread per person, or one tile block per person).

σ is annealed from ``sigma_start`` to ``sigma`` over the first half of the iterations (graduated non-convexity):
a wide Gaussian first pulls limbs that start far from their keypoints.
"""

from __future__ import annotations

import warp as wp

from .energy import PRIOR_ELSEWHERE, fit_total, person_residuals, weight_total
from .fk import fk_person
from .projection import keypoint_world, project_point
from .types import DOF_SCALE, DOF_TRANSLATION, Kinematics, LMScratch, ModelArrays, PersonInputs

wp.set_module_options({"enable_backward": False})

MAX_STEP_ROT = wp.constant(0.6)
"""Largest change of a rotation DOF in one LM step [rad]."""
MAX_STEP_TRANS = wp.constant(0.5)
"""Largest change of a root translation in one LM step [m]."""
MAX_STEP_SCALE = wp.constant(0.05)
"""Largest change of a segment scale in one LM step."""
DAMPING_ABS = wp.constant(1.0e-4)
"""Absolute diagonal damping: keeps unobserved DOFs (no keypoint below them) still and the factorisation defined."""
LAMBDA_MIN = wp.constant(1.0e-5)
LAMBDA_MAX = wp.constant(1.0e6)
"""Bounds of the relative damping λ: past 1e6 a step is nil anyway, and λ must not overflow over many rejections."""
CONVERGED_STEP = wp.constant(1.0e-3)
"""An accepted LM step whose largest DOF change is below this [rad, m], once σ has annealed, ends the solve early."""
CONVERGED = wp.constant(-1)
"""``LMScratch.accept`` of a person whose solve has ended early (the tiled kernels skip it until the frame's end)."""
LAMBDA_DOWN = wp.constant(0.3)
LAMBDA_UP = wp.constant(5.0)


@wp.func
def person_iterations(p: int, iterations: int, inputs_in: PersonInputs) -> int:
    """Iterations person p runs: the launch's count, or the person's own cap where it is lower (0: no cap)."""
    own = inputs_in.iterations[p]
    if own > 0 and own < iterations:
        return own
    return iterations


@wp.func
def annealed_sigma(it: int, iterations: int, sigma_start: float, sigma_end: float) -> float:
    """σ [px] at iteration ``it``: geometric from ``sigma_start`` to ``sigma_end`` over the first half."""
    half = wp.max(iterations / 2, 1)
    a = wp.min(float(it) / float(half), 1.0)
    return sigma_start * wp.pow(sigma_end / sigma_start, a)


@wp.func
def applied_step(d: int, use_lm: int, best: float, step: float, model: ModelArrays) -> float:
    """DOF d after a step from the best pose.

    LM: the step capped per DOF kind, then projected into the joint limits (redundant DOFs, such as clavicle
    twist and shoulder flexion, otherwise take huge opposite steps along the near-null space). Gradient ascent:
    only segment scales are kept inside their bounds.
    """
    kind = model.dof_kind[d]
    if use_lm == 0:
        theta = best + step
        if kind == DOF_SCALE:
            theta = wp.clamp(theta, model.dof_lower[d], model.dof_upper[d])
        return theta
    cap = MAX_STEP_ROT
    if kind == DOF_TRANSLATION:
        cap = MAX_STEP_TRANS
    elif kind == DOF_SCALE:
        cap = MAX_STEP_SCALE
    return wp.clamp(best + wp.clamp(step, -cap, cap), model.dof_lower[d], model.dof_upper[d])


@wp.func
def lm_evaluate(p: int, it: int, iterations: int, use_lm: int, lm_lambda: float, w_limit: float, w_pose: float,
                w_floor: float, w_contact: float, model: ModelArrays, inputs_in: PersonInputs,
                dof_out: wp.array2d(dtype=float), kin_out: Kinematics, sc: LMScratch,
                prior_summed: int) -> int:  # fmt: skip
    """Iteration ``it`` of person p: apply the last step, evaluate F, accept or reject, adapt λ. Returns accept.

    ``iterations`` is person p's own count (:func:`person_iterations`): σ anneals over its first half.

    ``prior_summed`` = 1: the learned prior's quadratics at this pose are in ``sc.prior_cost[p]`` (summed in
    parallel by :func:`prior_sum`); they are used, and the sums cleared for the next iteration."""
    D = dof_out.shape[1]
    if it > 0:
        for d in range(D):
            dof_out[p, d] = applied_step(d, use_lm, sc.best[p, d], sc.step[p, d], model)
    else:
        sc.lam[p] = lm_lambda
    fk_person(p, model, inputs_in, dof_out, kin_out)
    # The learned prior's component: chosen at the warm start (it = 0), kept for the frame's iterations.
    k_use = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    if it > 0:
        k_use = sc.prior_k[p]
    if prior_summed != 0:
        k_use = PRIOR_ELSEWHERE
    res = person_residuals(p, model, inputs_in, dof_out, kin_out, w_limit, w_pose, w_floor, w_contact, k_use,
                           sc.kp_r2)  # fmt: skip
    prior = res[0]
    K = model.prior_const.shape[0]
    if prior_summed != 0 and K > 0:
        if it == 0:
            best_k = int(0)  # noqa: UP018 (a dynamic Warp variable)
            for k in range(1, K):
                if sc.prior_cost[p, k] + model.prior_const[k] < sc.prior_cost[p, best_k] + model.prior_const[best_k]:
                    best_k = k
            sc.prior_k[p] = best_k
        kk = sc.prior_k[p]
        prior += sc.prior_cost[p, kk] + model.prior_const[kk]
        for k in range(K):
            sc.prior_cost[p, k] = 0.0
    elif it == 0:
        sc.prior_k[p] = int(res[1])
    # A step is judged at the σ it was computed for; the best pose's residuals are kept, so its cost at that σ is
    # exact even while σ anneals.
    s0, s1 = inputs_in.sigma_start[p], inputs_in.sigma[p]
    s_step = annealed_sigma(wp.max(it - 1, 0), iterations, s0, s1)
    f = fit_total(p, s_step, inputs_in.obs_w, sc.kp_r2) + prior
    accept = it == 0 or use_lm == 0
    if not accept:
        accept = f < fit_total(p, s_step, inputs_in.obs_w, sc.best_r2) + sc.prior_best[p]
    if accept:
        sc.prior_best[p] = prior
        for d in range(D):
            sc.best[p, d] = dof_out[p, d]
        for k in range(sc.kp_r2.shape[1]):
            sc.best_r2[p, k] = sc.kp_r2[p, k]
        if it > 0:
            sc.lam[p] = wp.max(sc.lam[p] * LAMBDA_DOWN, LAMBDA_MIN)
    else:
        sc.lam[p] = wp.min(sc.lam[p] * LAMBDA_UP, LAMBDA_MAX)
    sc.accept[p] = int(accept)
    sc.sigma_lin[p] = annealed_sigma(it, iterations, s0, s1)
    return int(accept)


@wp.func
def lm_converged(p: int, it: int, iterations: int, accept: int, D: int, sc: LMScratch) -> int:
    """1 when person p's solve may end after iteration ``it``: σ has annealed and the accepted step just taken
    moved no DOF by more than CONVERGED_STEP (both implementations stop on this rule, so they agree)."""
    if accept == 0 or it <= iterations / 2 + 1 or it >= iterations:
        return 0
    big = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for d in range(D):
        big = wp.max(big, wp.abs(sc.step[p, d]))
    return int(big < CONVERGED_STEP)


@wp.func
def lm_finish(p: int, model: ModelArrays, inputs_in: PersonInputs, dof_out: wp.array2d(dtype=float),
              kin_out: Kinematics, sc: LMScratch, kp_px_out: wp.array2d(dtype=wp.vec2),
              energy_out: wp.array(dtype=float)):  # fmt: skip
    """Leave the best pose with its FK, reprojection [px] and E = Σw − F at the final σ."""
    for d in range(dof_out.shape[1]):
        dof_out[p, d] = sc.best[p, d]
    fk_person(p, model, inputs_in, dof_out, kin_out)
    f_best = fit_total(p, inputs_in.sigma[p], inputs_in.obs_w, sc.best_r2) + sc.prior_best[p]
    for k in range(model.kp_joint.shape[0]):
        kp_px_out[p, k] = project_point(keypoint_world(p, k, model, inputs_in, kin_out), inputs_in.camera[p])
    energy_out[p] = weight_total(p, inputs_in.obs_w) - f_best


@wp.func
def prior_sum(p: int, i: int, it: int, model: ModelArrays, dof_in: wp.array2d(dtype=float), sc: LMScratch):
    """Thread (p, i) of the parallel learned-prior evaluation: row i of δᵀP_kδ at the pose iteration ``it`` will
    evaluate (the step applied to the best pose, as :func:`lm_evaluate` does; the warm start at it = 0), added into
    ``sc.prior_cost[p, k]`` — for every component at it = 0 (the frame's choice), else for the frame's component.

    One thread summing all n² terms is the slowest part of a GPU frame; n threads of n terms each are not."""
    a = model.prior_dof[i]
    k0 = int(0)  # noqa: UP018 (a dynamic Warp variable)
    k1 = model.prior_const.shape[0]
    if it > 0:
        k0 = sc.prior_k[p]
        k1 = k0 + 1
    ta = dof_in[p, a]
    if it > 0:
        ta = applied_step(a, 1, sc.best[p, a], sc.step[p, a], model)
    for k in range(k0, k1):
        row = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
        for nb in range(model.prior_nbr_n[i]):
            b = model.prior_dof[model.prior_nbr[i, nb]]
            tb = dof_in[p, b]
            if it > 0:
                tb = applied_step(b, 1, sc.best[p, b], sc.step[p, b], model)
            row += model.prior_prec[k, a, b] * (tb - model.prior_mean[k, b])
        wp.atomic_add(sc.prior_cost, p, k, (ta - model.prior_mean[k, a]) * row)
