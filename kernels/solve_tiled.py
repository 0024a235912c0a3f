"""The LM implementation for GPUs: the iteration of :mod:`.lm`, with the normal equations and the Cholesky
factorisation done by one thread block per person with Warp tiles.

One thread per person suits CPUs, where Warp runs a launch on one core anyway; on a GPU that thread walks a 63×63
factorisation through global memory alone, and online frames with few persons are latency-bound. Here every
iteration is three launches (captured in a CUDA graph by the caller):

1. per person: :func:`.lm.lm_evaluate` (apply the last step, FK, cost, acceptance, damping); a person whose
   solve has converged (:func:`.lm.lm_converged`, the per-thread rule) is marked and skipped by every later launch
   of the frame, so its blocks return at once;
2. per (person, keypoint or DOF): the IRLS-weighted Jacobian rows √ω·J and residuals √ω·r, and the DOF terms;
3. per person, a block of ``BLOCK`` threads: H = (√ωJ)ᵀ(√ωJ) + diag, g = (√ωJ)ᵀ(√ωr) + DOF terms, the damped
   Cholesky solve.

Limits: DOFs ≤ TILE and 2·keypoints + foot keypoints ≤ TILE (TILE = 64: the human skeleton has 63 DOFs, BODY_25
50 reprojection rows and 4 floor rows).
"""

from __future__ import annotations

import warp as wp

from .energy import (
    contact_height,
    contact_weight,
    keypoint_linearisation,
    lowest_contact,
    person_dof_terms,
    prior_gradient_row,
)
from .jacobian import keypoint_rows
from .lm import CONVERGED, DAMPING_ABS, lm_converged, lm_evaluate, lm_finish, person_iterations, prior_sum
from .projection import keypoint_world, project_jacobian_u, project_jacobian_v
from .types import Kinematics, LMScratch, ModelArrays, PersonInputs

wp.set_module_options({"enable_backward": False})

TILE = 64
BLOCK = 128
"""Threads per person in the normal-equations launch (65,536 slots on an H200: 64 / 128 / 256 threads 18.7 / 13.0 /
16.4 ms)."""


@wp.kernel
def evaluate_kernel(it: int, iterations: int, lm_lambda: float, w_limit: float, w_pose: float, w_floor: float,
                    w_contact: float, model: ModelArrays, inputs_in: PersonInputs, dof_out: wp.array2d(dtype=float),
                    kin_out: Kinematics, sc: LMScratch, kp_px_out: wp.array2d(dtype=wp.vec2),
                    energy_out: wp.array(dtype=float)):  # fmt: skip
    p = wp.tid()
    if inputs_in.active[p] == 0:
        return
    n = person_iterations(p, iterations, inputs_in)
    if it == 0 or sc.accept[p] != CONVERGED:
        sc.ran[p] = it
        accept = lm_evaluate(p, it, n, 1, lm_lambda, w_limit, w_pose, w_floor, w_contact, model, inputs_in, dof_out,
                             kin_out, sc, 1)  # fmt: skip
        # Past its own count (or converged) p is done: the later launches of this frame skip it.
        if it >= n or lm_converged(p, it, n, accept, dof_out.shape[1], sc) != 0:
            sc.accept[p] = CONVERGED
    if it == iterations:
        lm_finish(p, model, inputs_in, dof_out, kin_out, sc, kp_px_out, energy_out)


@wp.kernel
def prior_sum_kernel(it: int, model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float),
                     sc: LMScratch):  # fmt: skip
    # Threads (p, i): row i of the learned prior's quadratics at the pose about to be evaluated (see prior_sum).
    p, i = wp.tid()
    if inputs_in.active[p] == 0 or (it > 0 and sc.accept[p] == CONVERGED):
        return
    prior_sum(p, i, it, model, dof_in, sc)


@wp.kernel
def weighted_rows_kernel(w_limit: float, w_pose: float, w_floor: float, w_contact: float, model: ModelArrays,
                         inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float), kin_in: Kinematics,
                         sc: LMScratch):  # fmt: skip
    # Threads (p, t): t < K fills keypoint t's two weighted rows (and a foot's floor row), t ≥ K the DOF terms of
    # DOF t − K.
    p, t = wp.tid()
    if inputs_in.active[p] == 0 or sc.accept[p] != 1:  # rejected (the rows stand) or converged
        return
    K = model.kp_joint.shape[0]
    if t >= K:
        d = t - K
        terms = person_dof_terms(p, d, model, inputs_in, dof_in, w_limit, w_pose)
        sc.prior_h[p, d] = terms[2]
        g = terms[1]
        if sc.prior_k[p] >= 0:  # the learned prior's gradient row; its Hessian block is added by the solve
            g += prior_gradient_row(p, sc.prior_k[p], d, model, dof_in)
        sc.prior_g[p, d] = g
        return
    x = keypoint_world(p, t, model, inputs_in, kin_in)
    lin = keypoint_linearisation(p, t, x, sc.sigma_lin[p], inputs_in)
    sq = wp.sqrt(lin[2])
    sc.rw[p, 2 * t] = sq * lin[0]
    sc.rw[p, 2 * t + 1] = sq * lin[1]
    # A missing keypoint (ω = 0) writes zero rows; so does a foot whose floor term is inactive.
    row_f = model.kp_contact_row[t]
    jf = wp.vec3(0.0)
    if row_f >= 0:
        lowest = lowest_contact(p, model, inputs_in, kin_in)
        h = contact_height(p, t, x, inputs_in)
        sf = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
        if lowest >= 0:
            sf = wp.sqrt(contact_weight(h, t == lowest, w_floor, w_contact))
        f = inputs_in.floor[p]
        jf = wp.vec3(f[0], f[1], f[2]) * sf
        sc.rw[p, row_f] = sf * h
    cam = inputs_in.camera[p]
    keypoint_rows(p, t, x, project_jacobian_u(x, cam) * sq, project_jacobian_v(x, cam) * sq, jf, row_f, model,
                  dof_in, kin_in, sc.jw)  # fmt: skip


@wp.func
def _square(x: float) -> float:
    return x * x


@wp.kernel
def normal_solve_kernel(active: wp.array(dtype=int), accept_in: wp.array(dtype=int), lam_in: wp.array(dtype=float),
                        jw_in: wp.array3d(dtype=float), rw_in: wp.array2d(dtype=float),
                        prior_h_in: wp.array2d(dtype=float), prior_g_in: wp.array2d(dtype=float),
                        prior_k_in: wp.array(dtype=int), prior_prec_in: wp.array3d(dtype=float),
                        prior_diag_in: wp.array2d(dtype=float), hess_out: wp.array3d(dtype=float),
                        hdiag_out: wp.array2d(dtype=float), grad_out: wp.array2d(dtype=float),
                        step_out: wp.array2d(dtype=float)):  # fmt: skip
    # The LMScratch arrays one by one: tile loads take arrays, not struct members. Few shared tiles (the Jacobian,
    # H, its damped copy factorised in place), and no identity tile: a block's shared memory bounds how many blocks
    # an SM holds, and with the earlier seven 16 KB tiles it held two (65,536 slots on an H200: 27.0 → 18.7 ms at 64
    # threads, 13.0 ms at 128).
    p = wp.tid()
    if active[p] == 0 or accept_in[p] == CONVERGED:
        return
    k = prior_k_in[p]
    if k < 0:
        k = prior_prec_in.shape[0] - 1  # the all-zero component
    fresh = accept_in[p] != 0  # else the last step was rejected: the system stands, only λ changed
    src = hess_out[p]
    if fresh:
        src = prior_prec_in[k]
    h = wp.tile_load(src, shape=(TILE, TILE), storage="shared")
    g = wp.tile_reshape(wp.tile_load(grad_out[p], shape=TILE, storage="shared"), shape=(TILE, 1))
    ph = wp.tile_load(prior_h_in[p], shape=TILE)
    if fresh:
        J = wp.tile_load(jw_in[p], shape=(TILE, TILE), storage="shared")
        Jt = wp.tile_transpose(J)
        wp.tile_matmul(Jt, J, h)  # h = P_k + JᵀJ
        r = wp.tile_reshape(wp.tile_load(rw_in[p], shape=TILE, storage="shared"), shape=(TILE, 1))
        wp.tile_matmul(Jt, r, g, alpha=1.0, beta=0.0)
        g1 = g + wp.tile_reshape(wp.tile_load(prior_g_in[p], shape=TILE), shape=(TILE, 1))
        d = wp.tile_sum(wp.tile_map(_square, J), axis=0) + wp.tile_load(prior_diag_in[k], shape=TILE) + ph
        wp.tile_store(hess_out[p], h)
        wp.tile_store(hdiag_out[p], d)
        wp.tile_store(grad_out[p], wp.tile_reshape(g1, shape=(TILE,)))
    # H + λ·diag(H) + ε·I, with H = h + diag(prior_h)
    d = wp.tile_load(hdiag_out[p], shape=TILE)
    a = wp.tile_diag_add(h, ph + d * lam_in[p] + wp.tile_full(shape=TILE, value=DAMPING_ABS, dtype=float))
    wp.tile_cholesky_inplace(a)
    # grad_out[p] was stored above by each thread's own register elements and is read back block-wide: the barriers
    # inside tile_diag_add and the factorisation order the two (hdiag's round trip stays within each thread).
    x = wp.tile_load(grad_out[p], shape=TILE, storage="shared") * -1.0
    wp.tile_cholesky_solve_inplace(a, x)
    wp.tile_store(step_out[p], x)


@wp.kernel
def add_diagonal_kernel(d_in: wp.array2d(dtype=float), m_out: wp.array3d(dtype=float)):
    p, i = wp.tid()
    m_out[p, i, i] = m_out[p, i, i] + d_in[p, i]
