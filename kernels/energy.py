"""The per-person energy of paper Eq. 1: each term written once, as the Warp functions every solver path runs.

    E = E_FIT − w_L·E_L − w_A·E_A − w_P·E_P
    E_FIT = Σ_k w_k · exp(−‖Φ(f_k(θ)) − j_k‖² / σ²)            (Eq. 5; w_k the detector confidence)
    E_L   = Σ_d (max(0, θ_d − hi_d) + min(0, θ_d − lo_d))²      (joint limits) [rad²]
    E_A   = Σ_d s_d · (θ_d − θ̂_d)²                              (smoothness against the motion prediction θ̂)
    E_P   = Σ_d prior_d · θ_d² + min_k [δ_kᵀ P_k δ_k + c_k]         (pose prior; not in the paper)
    E_F   = Σ_feet min(0, h_k)²,  E_C = h_low²                    (floor: feet not below it, the lowest on it)

E_P's first sum pulls DOFs toward the rest pose; the second is the learned Gaussian-mixture prior over the DOFs it
covers (δ_k = θ − μ_k; :mod:`wtrack.prior`), its weight folded into P_k and c_k. ``energy()`` takes the best
component; the solvers take it at each frame's warm start and keep it for the frame (:func:`prior_component`),
and the step is the exact Gauss–Newton step of that quadratic.

E_F and E_C (not in the paper) act where a floor is known: h_k is a foot keypoint's height above the floor minus its
height when standing [m], and h_low the lowest of them. E also subtracts w_F·E_F + w_C·E_C.

Maximising E is minimising the cost F = Σ_k w_k(1 − exp(−r_k²/σ²)) + w_L·E_L + w_A·E_A + w_P·E_P (+ floor) = Σ w − E
(the fit term as a Welsch robust loss). The solvers linearise F by iteratively reweighted least squares: with
ω_k = w_k/σ²·exp(−r_k²/σ²) and the residual Jacobian J_k, g = ½∇F = Σ_k ω_k J_kᵀ r_k + (prior terms) and the
Gauss–Newton matrix H = Σ_k ω_k J_kᵀ J_k + diag(prior terms).

σ [px] is per person; w_A·(history present) is ``inputs.smooth_w``; s_d is ``model.dof_smooth`` (for the segment
scales times ``inputs.scale_w``, per person: how firmly the person's segment lengths are already known).
"""

from __future__ import annotations

import warp as wp

from .fk import fk_person
from .jacobian import chain_derivative
from .projection import keypoint_world, project_jacobian_u, project_jacobian_v, project_point
from .types import DOF_SCALE, Data, Kinematics, Model, ModelArrays, PersonInputs, SolveParams

wp.set_module_options({"enable_backward": False})

PRIOR_ELSEWHERE = wp.constant(-2)
"""``prior_k`` value telling :func:`person_residuals` that the caller adds the learned prior's cost itself."""


@wp.func
def limit_violation(theta: float, lo: float, hi: float) -> float:
    """Signed distance [rad] outside [lo, hi], 0 inside."""
    return wp.max(theta - hi, 0.0) + wp.min(theta - lo, 0.0)


@wp.func
def dof_terms(theta: float, pred: float, lo: float, hi: float, smooth: float, prior: float,
              w_limit: float) -> wp.vec3:  # fmt: skip
    """One DOF's limit, smoothness and pose-prior terms: (cost, ½ dF/dθ, ½ d²F/dθ²).

    ``smooth`` is w_A·s_d of the person, ``prior`` is w_P·prior_d.
    """
    v = limit_violation(theta, lo, hi)
    delta = theta - pred
    cost = w_limit * v * v + smooth * delta * delta + prior * theta * theta
    h = smooth + prior
    if v != 0.0:
        h += w_limit
    return wp.vec3(cost, smooth * delta + w_limit * v + prior * theta, h)


@wp.func
def person_dof_terms(p: int, d: int, model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float),
                     w_limit: float, w_pose: float) -> wp.vec3:  # fmt: skip
    """:func:`dof_terms` of DOF d of person p."""
    smooth = inputs_in.smooth_w[p] * model.dof_smooth[d]
    if model.dof_kind[d] == DOF_SCALE:
        smooth *= inputs_in.scale_w[p]
    return dof_terms(dof_in[p, d], inputs_in.dof_pred[p, d], model.dof_lower[d], model.dof_upper[d], smooth,
                     w_pose * model.dof_prior[d], w_limit)  # fmt: skip


@wp.func
def prior_cost(p: int, k: int, model: ModelArrays, dof_in: wp.array2d(dtype=float)) -> float:
    """δ_kᵀP_kδ_k + c_k of the learned prior's component k at person p's pose (n²/2 multiply-adds)."""
    c = model.prior_const[k]
    n = model.prior_dof.shape[0]
    for i in range(n):
        a = model.prior_dof[i]
        da = dof_in[p, a] - model.prior_mean[k, a]
        acc = 0.5 * model.prior_prec[k, a, a] * da
        for nb in range(model.prior_nbr_lower[i] - 1):  # the non-zero entries left of the diagonal
            b = model.prior_dof[model.prior_nbr[i, nb]]
            acc += model.prior_prec[k, a, b] * (dof_in[p, b] - model.prior_mean[k, b])
        c += 2.0 * da * acc
    return c


@wp.func
def prior_component(p: int, model: ModelArrays, dof_in: wp.array2d(dtype=float), k_fixed: int) -> wp.vec2:
    """(k, cost) of the learned pose prior at person p's pose: component ``k_fixed``, or with ``k_fixed`` = -1 the
    best one, min_k δ_kᵀP_kδ_k + c_k. k = -1 and cost 0 where the model has no learned prior.

    The solvers choose k once per frame, at the warm start (the best component's choice costs K times one
    component's, which on a GPU thread is the frame's largest serial cost), and keep it for the frame's iterations:
    every step is judged on one quadratic.
    """
    K = model.prior_const.shape[0]
    if K == 0:
        return wp.vec2(-1.0, 0.0)
    if k_fixed >= 0:
        return wp.vec2(float(k_fixed), prior_cost(p, k_fixed, model, dof_in))
    best = int(0)  # noqa: UP018 (a dynamic Warp variable)
    low = prior_cost(p, 0, model, dof_in)
    for k in range(1, K):
        c = prior_cost(p, k, model, dof_in)
        if c < low:
            best = k
            low = c
    return wp.vec2(float(best), low)


@wp.func
def prior_gradient_row(p: int, k: int, a: int, model: ModelArrays, dof_in: wp.array2d(dtype=float)) -> float:
    """½ ∂E_P/∂θ_a of the learned prior's component k: (P_k δ_k)_a (0 for a DOF the prior does not cover)."""
    g = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    i = model.prior_index[a]
    if i < 0:
        return g
    for nb in range(model.prior_nbr_n[i]):
        b = model.prior_dof[model.prior_nbr[i, nb]]
        g += model.prior_prec[k, a, b] * (dof_in[p, b] - model.prior_mean[k, b])
    return g


@wp.func
def contact_height(p: int, k: int, x: wp.vec3, inputs_in: PersonInputs) -> float:
    """Height [m] of keypoint k (at camera-frame x) above the floor, less its height when standing."""
    f = inputs_in.floor[p]
    return f[0] * x[0] + f[1] * x[1] + f[2] * x[2] + f[3] - inputs_in.kp_floor[p, k]


@wp.func
def lowest_contact(p: int, model: ModelArrays, inputs_in: PersonInputs, kin_in: Kinematics) -> int:
    """The foot keypoint nearest the floor (relative to standing), -1 where no floor is known."""
    f = inputs_in.floor[p]
    best = int(-1)  # noqa: UP018 (a dynamic Warp variable)
    low = float(1.0e9)  # noqa: UP018 (a dynamic Warp variable)
    if f[0] == 0.0 and f[1] == 0.0 and f[2] == 0.0:
        return best
    for k in range(model.kp_joint.shape[0]):
        if model.kp_contact_row[k] >= 0:
            h = contact_height(p, k, keypoint_world(p, k, model, inputs_in, kin_in), inputs_in)
            if h < low:
                low = h
                best = k
    return best


@wp.func
def contact_weight(h: float, lowest: bool, w_floor: float, w_contact: float) -> float:
    """Weight ω of a foot's floor residual h [m] (cost ω·h²): penetration, plus contact for the lowest foot."""
    w = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    if h < 0.0:
        w = w_floor
    if lowest:
        w += w_contact
    return w


@wp.func
def fit_cost(w: float, r2: float, s2: float) -> float:
    """One keypoint's Welsch cost w(1 − exp(−r²/σ²)) (r² [px²], σ² [px²])."""
    return w * (1.0 - wp.exp(-r2 / s2))


@wp.func
def fit_weight(w: float, r2: float, s2: float) -> float:
    """The IRLS weight ω = w/σ²·exp(−r²/σ²) [1/px²] that makes ½ω·r² osculate the Welsch cost."""
    return w / s2 * wp.exp(-r2 / s2)


@wp.func
def keypoint_residual(p: int, k: int, model: ModelArrays, inputs_in: PersonInputs, kin_in: Kinematics) -> wp.vec2:
    """Reprojection residual r = Φ(f_k(θ)) − j_k [px] of keypoint k of person p (FK evaluated)."""
    x = keypoint_world(p, k, model, inputs_in, kin_in)
    return project_point(x, inputs_in.camera[p]) - inputs_in.obs_px[p, k]


@wp.func
def person_residuals(p: int, model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float),
                     kin_in: Kinematics, w_limit: float, w_pose: float, w_floor: float, w_contact: float,
                     prior_k: int, r2_out: wp.array2d(dtype=float)) -> wp.vec2:  # fmt: skip
    """Squared reprojection errors [px²] into r2_out[p]; returns (the σ-independent part of the cost
    w_L·E_L + w_A·E_A + w_P·E_P + w_F·E_F + w_C·E_C, the learned prior's component k or -1). ``prior_k``: the
    component to use, -1 for the best (see :func:`prior_component`), PRIOR_ELSEWHERE to leave the learned prior
    out (the tiled solver evaluates it in parallel)."""
    lowest = lowest_contact(p, model, inputs_in, kin_in)
    prior = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for k in range(model.kp_joint.shape[0]):
        r = keypoint_residual(p, k, model, inputs_in, kin_in)
        r2_out[p, k] = wp.dot(r, r)
        if lowest >= 0 and model.kp_contact_row[k] >= 0:
            h = contact_height(p, k, keypoint_world(p, k, model, inputs_in, kin_in), inputs_in)
            prior += contact_weight(h, k == lowest, w_floor, w_contact) * h * h
    for d in range(dof_in.shape[1]):
        prior += person_dof_terms(p, d, model, inputs_in, dof_in, w_limit, w_pose)[0]
    if prior_k == PRIOR_ELSEWHERE:
        return wp.vec2(prior, -1.0)
    learned = prior_component(p, model, dof_in, prior_k)
    return wp.vec2(prior + learned[1], learned[0])


@wp.func
def fit_total(p: int, sigma_p: float, obs_w: wp.array2d(dtype=float), r2_in: wp.array2d(dtype=float)) -> float:
    """Σ_k w_k (1 − exp(−r_k²/σ²)): the Welsch form of −E_FIT (up to the constant Σ w)."""
    f = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    s2 = sigma_p * sigma_p
    for k in range(obs_w.shape[1]):
        w = obs_w[p, k]
        if w > 0.0:
            f += fit_cost(w, r2_in[p, k], s2)
    return f


@wp.func
def weight_total(p: int, obs_w: wp.array2d(dtype=float)) -> float:
    """Σ_k w_k: the largest E_FIT (every keypoint hit exactly)."""
    s = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    for k in range(obs_w.shape[1]):
        s += wp.max(obs_w[p, k], 0.0)
    return s


@wp.func
def keypoint_linearisation(p: int, k: int, x: wp.vec3, sigma_p: float, inputs_in: PersonInputs) -> wp.vec3:
    """(r_u, r_v, ω) of keypoint k at camera-frame position x [m] and σ [px]: its residual [px] and IRLS weight
    [1/px²] (ω = 0 for a missing keypoint)."""
    w = inputs_in.obs_w[p, k]
    if w <= 0.0:
        return wp.vec3(0.0)
    r = project_point(x, inputs_in.camera[p]) - inputs_in.obs_px[p, k]
    return wp.vec3(r[0], r[1], fit_weight(w, wp.dot(r, r), sigma_p * sigma_p))


@wp.func
def normal_equations(p: int, sigma_p: float, model: ModelArrays, inputs_in: PersonInputs,
                     dof_in: wp.array2d(dtype=float), kin_in: Kinematics, w_limit: float, w_pose: float,
                     w_floor: float, w_contact: float, prior_k: int, rows: wp.array2d(dtype=wp.vec2),
                     hess_out: wp.array3d(dtype=float), grad_out: wp.array2d(dtype=float)):  # fmt: skip
    """g = ½∇F and the lower triangle of H (see the module docstring) of person p, by one thread; ``prior_k`` is
    the learned prior's component (-1: none).

    Only the DOFs on a keypoint's chain have non-zero columns: they are gathered into ``rows[p]`` ([P, C]
    scratch), so the rank-2 update touches C² entries instead of D².
    """
    D = dof_in.shape[1]
    for a in range(D):
        grad_out[p, a] = 0.0
        for b in range(a + 1):
            hess_out[p, a, b] = 0.0
    cam = inputs_in.camera[p]
    for k in range(model.kp_joint.shape[0]):
        if inputs_in.obs_w[p, k] > 0.0:
            x = keypoint_world(p, k, model, inputs_in, kin_in)
            lin = keypoint_linearisation(p, k, x, sigma_p, inputs_in)
            omega = lin[2]
            r = wp.vec2(lin[0], lin[1])
            ju = project_jacobian_u(x, cam)
            jv = project_jacobian_v(x, cam)
            n = int(0)  # noqa: UP018 (a dynamic Warp variable)
            for i in range(model.kp_chain_dof.shape[1]):
                if model.kp_chain_dof[k, i] < 0:
                    break
                dx = chain_derivative(p, k, i, x, model, dof_in, kin_in)
                rows[p, i] = wp.vec2(wp.dot(ju, dx), wp.dot(jv, dx))
                n = i + 1
            for a in range(n):
                da = model.kp_chain_dof[k, a]
                ra = rows[p, a]
                grad_out[p, da] = grad_out[p, da] + omega * wp.dot(ra, r)
                for b in range(n):
                    db = model.kp_chain_dof[k, b]
                    # A scale shared by several bones of the chain appears once per bone: the sums add its columns.
                    if db <= da:
                        hess_out[p, da, db] = hess_out[p, da, db] + omega * wp.dot(ra, rows[p, b])
    lowest = lowest_contact(p, model, inputs_in, kin_in)
    if lowest >= 0:
        up = wp.vec3(inputs_in.floor[p][0], inputs_in.floor[p][1], inputs_in.floor[p][2])
        for k in range(model.kp_joint.shape[0]):
            if model.kp_contact_row[k] >= 0:
                x = keypoint_world(p, k, model, inputs_in, kin_in)
                h = contact_height(p, k, x, inputs_in)
                omega = contact_weight(h, k == lowest, w_floor, w_contact)
                if omega > 0.0:
                    # One residual row: dh/dθ = up·dx/dθ along the foot's chain.
                    n = int(0)  # noqa: UP018 (a dynamic Warp variable)
                    for i in range(model.kp_chain_dof.shape[1]):
                        if model.kp_chain_dof[k, i] < 0:
                            break
                        rows[p, i] = wp.vec2(wp.dot(up, chain_derivative(p, k, i, x, model, dof_in, kin_in)), 0.0)
                        n = i + 1
                    for a in range(n):
                        da = model.kp_chain_dof[k, a]
                        grad_out[p, da] = grad_out[p, da] + omega * rows[p, a][0] * h
                        for b in range(n):
                            db = model.kp_chain_dof[k, b]
                            if db <= da:
                                hess_out[p, da, db] = hess_out[p, da, db] + omega * rows[p, a][0] * rows[p, b][0]
    for d in range(D):
        t = person_dof_terms(p, d, model, inputs_in, dof_in, w_limit, w_pose)
        hess_out[p, d, d] = hess_out[p, d, d] + t[2]
        grad_out[p, d] = grad_out[p, d] + t[1]
    k = prior_k
    if k >= 0:
        # The best component's quadratic: ½∇ = P_k δ_k, ½∇² = P_k (dense over the covered DOFs, ascending).
        for i in range(model.prior_dof.shape[0]):
            a = model.prior_dof[i]
            grad_out[p, a] = grad_out[p, a] + prior_gradient_row(p, k, a, model, dof_in)
            for nb in range(model.prior_nbr_lower[i]):
                b = model.prior_dof[model.prior_nbr[i, nb]]
                hess_out[p, a, b] = hess_out[p, a, b] + model.prior_prec[k, a, b]


@wp.kernel
def _energy(model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float), w_limit: float,
            w_pose: float, w_floor: float, w_contact: float, kin_out: Kinematics, r2_out: wp.array2d(dtype=float),
            energy_out: wp.array(dtype=float)):  # fmt: skip
    p = wp.tid()
    if inputs_in.active[p] == 0:
        return
    fk_person(p, model, inputs_in, dof_in, kin_out)
    prior = person_residuals(p, model, inputs_in, dof_in, kin_out, w_limit, w_pose, w_floor, w_contact, -1,
                             r2_out)[0]  # fmt: skip
    f = fit_total(p, inputs_in.sigma[p], inputs_in.obs_w, r2_out) + prior
    energy_out[p] = weight_total(p, inputs_in.obs_w) - f


def energy(model: Model, data: Data, params: SolveParams) -> None:
    """E of Eq. 1 at ``data.dof`` and σ = ``data.inputs.sigma`` for every active person into ``data.energy``.

    Runs FK (into ``data.kin``); the cost is the one the solvers minimise (E = Σ w − F).
    """
    r2 = wp.zeros((data.person_capacity, model.keypoint_count), dtype=float, device=data.device)
    wp.launch(
        _energy,
        dim=data.person_capacity,
        inputs=[
            model.arrays,
            data.inputs,
            data.dof,
            float(params.w_limit),
            float(params.w_pose),
            float(params.w_floor),
            float(params.w_contact),
        ],
        outputs=[data.kin, r2, data.energy],
        device=data.device,
    )
