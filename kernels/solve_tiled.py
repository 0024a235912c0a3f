"""The per-frame LM solve for GPUs: the same projected Levenberg–Marquardt/IRLS as ``solve_lm``, with the
normal equations and the Cholesky factorisation done by one thread block per person with Warp tiles.

One thread per person (``solve_lm``) suits CPUs, where Warp runs a launch on one core anyway; on a GPU that thread
walks a 63×63 factorisation through global memory alone, and online frames with few persons are latency-bound.
Here every iteration is three launches, captured in a CUDA graph by the tracker:

1. per person: apply the last step, FK, residuals, the step's acceptance, the prior terms (as ``solve_lm``);
2. per (person, keypoint): the two IRLS-weighted Jacobian rows √ω·J and residuals √ω·r;
3. per person, a block of ``BLOCK`` threads: H = (√ωJ)ᵀ(√ωJ) + priors, g, the damped Cholesky solve.

Limits: DOFs ≤ TILE and 2·keypoints ≤ TILE (TILE = 64: the human skeleton has 63 DOFs and BODY_25 50 rows).
"""

from __future__ import annotations

import warp as wp

from .fk import fk_person
from .jacobian import keypoint_rows
from .math import project_jacobian_u, project_jacobian_v, project_point
from .projection import keypoint_world
from .solve import (
    DAMPING_ABS,
    annealed_sigma,
    data_cost,
    finish_person,
    person_residuals,
    prior_terms,
    projected_step,
)
from .types import Data, Model, SolveParams

wp.set_module_options({"enable_backward": False})

TILE = 64
BLOCK = 64


@wp.kernel
def _eval(
    it: int,
    iterations: int,
    w_limit: float,
    w_pose: float,
    lm_lambda: float,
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
    step: wp.array3d[float],
    # Data in/out:
    dof: wp.array2d[float],
    best: wp.array2d[float],
    best_r2: wp.array2d[float],
    kp_r2: wp.array2d[float],
    lam: wp.array[float],
    prior_best: wp.array[float],
    accept_out: wp.array[int],
    prior_h: wp.array2d[float],
    prior_g: wp.array3d[float],
    # Data out:
    joint_pos_out: wp.array2d[wp.vec3],
    joint_rot_out: wp.array2d[wp.quat],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    kp_px_out: wp.array2d[wp.vec2],
    energy_out: wp.array[float],
):
    p = wp.tid()
    if active[p] == 0:
        return
    D = dof.shape[1]
    if it > 0:
        for d in range(D):
            dof[p, d] = projected_step(d, best[p, d], step[p, d, 0], dof_kind, dof_lower[d], dof_upper[d])
    else:
        lam[p] = lm_lambda
    fk_person(
        p, joint_parent, joint_dof_start, joint_dof_count, joint_scale_dof, dof_axis, bone_offset, root_base, dof,
        joint_pos_out, joint_rot_out, dof_axis_w, dof_pivot_w,
    )  # fmt: skip
    prior = person_residuals(
        p, w_limit, w_pose, dof_lower, dof_upper, dof_smooth, dof_prior, kp_joint, kp_offset, camera, obs_px,
        smooth_w, dof, dof_pred, joint_pos_out, joint_rot_out, kp_r2,
    )  # fmt: skip
    s_step = annealed_sigma(wp.max(it - 1, 0), iterations, sigma_start[p], sigma[p])
    f = data_cost(p, s_step, obs_w, kp_r2) + prior
    accept = it == 0
    if not accept:
        accept = f < data_cost(p, s_step, obs_w, best_r2) + prior_best[p]
    if accept:
        prior_best[p] = prior
        for d in range(D):
            best[p, d] = dof[p, d]
        for k in range(kp_r2.shape[1]):
            best_r2[p, k] = kp_r2[p, k]
        if it > 0:
            lam[p] = wp.max(lam[p] * 0.3, 1.0e-5)
    else:
        lam[p] = lam[p] * 5.0
    accept_out[p] = int(accept)
    if it == iterations:
        # Leave the best pose, with its FK, reprojection and energy.
        for d in range(D):
            dof[p, d] = best[p, d]
        fk_person(
            p, joint_parent, joint_dof_start, joint_dof_count, joint_scale_dof, dof_axis, bone_offset, root_base,
            dof, joint_pos_out, joint_rot_out, dof_axis_w, dof_pivot_w,
        )  # fmt: skip
        f_best = data_cost(p, sigma[p], obs_w, best_r2) + prior_best[p]
        finish_person(p, f_best, kp_joint, kp_offset, camera, obs_w, joint_pos_out, joint_rot_out, kp_px_out,
                      energy_out)  # fmt: skip
        return
    if accept:
        sw = smooth_w[p]
        for d in range(D):
            hg = prior_terms(dof[p, d], dof_pred[p, d], dof_lower[d], dof_upper[d], sw * dof_smooth[d],
                             w_pose * dof_prior[d], w_limit)  # fmt: skip
            prior_h[p, d] = hg[0]
            prior_g[p, d, 0] = hg[1]


@wp.kernel
def _rows(
    it: int,
    iterations: int,
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_kind: wp.array[int],
    kp_joint: wp.array[int],
    # Data in:
    active: wp.array[int],
    accept: wp.array[int],
    kp_offset: wp.array2d[wp.vec3],
    camera: wp.array[wp.vec4],
    obs_px: wp.array2d[wp.vec2],
    obs_w: wp.array2d[float],
    sigma: wp.array[float],
    sigma_start: wp.array[float],
    dof: wp.array2d[float],
    joint_pos: wp.array2d[wp.vec3],
    joint_rot: wp.array2d[wp.quat],
    dof_axis_w: wp.array2d[wp.vec3],
    dof_pivot_w: wp.array2d[wp.vec3],
    # Data out:
    jw: wp.array3d[float],
    rw: wp.array3d[float],
):
    p, k = wp.tid()
    if active[p] == 0 or accept[p] == 0 or it == iterations:
        return
    rw[p, 2 * k, 0] = 0.0
    rw[p, 2 * k + 1, 0] = 0.0
    w = obs_w[p, k]
    sq = float(0.0)  # noqa: UP018 (a dynamic Warp variable)
    x = keypoint_world(p, k, kp_joint, kp_offset, joint_pos, joint_rot)
    cam = camera[p]
    if w > 0.0:
        s = annealed_sigma(it, iterations, sigma_start[p], sigma[p])
        s2 = s * s
        r = project_point(x, cam) - obs_px[p, k]
        sq = wp.sqrt(w / s2 * wp.exp(-wp.dot(r, r) / s2))
        rw[p, 2 * k, 0] = sq * r[0]
        rw[p, 2 * k + 1, 0] = sq * r[1]
    # A missing keypoint (sq = 0) writes zero rows.
    keypoint_rows(
        p, k, x, project_jacobian_u(x, cam) * sq, project_jacobian_v(x, cam) * sq, joint_parent, joint_dof_start,
        joint_dof_count, joint_scale_dof, dof_kind, kp_joint, dof, joint_pos, dof_axis_w, dof_pivot_w, jw,
    )  # fmt: skip


@wp.func
def _damp(h: float, e: float, lam: float) -> float:
    """H + λ·diag(H) + ε·I elementwise (e is the identity's entry)."""
    return h + e * (lam * h + DAMPING_ABS)


@wp.kernel
def _normal_solve(
    it: int,
    iterations: int,
    active: wp.array[int],
    accept: wp.array[int],
    lam: wp.array[float],
    jw: wp.array3d[float],
    rw: wp.array3d[float],
    prior_h: wp.array2d[float],
    prior_g: wp.array3d[float],
    eye: wp.array2d[float],
    hess: wp.array3d[float],
    grad: wp.array3d[float],
    step: wp.array3d[float],
):
    p = wp.tid()
    if active[p] == 0 or it == iterations:
        return
    h = wp.tile_zeros(shape=(TILE, TILE), dtype=float)
    g = wp.tile_zeros(shape=(TILE, 1), dtype=float)
    if accept[p] != 0:
        J = wp.tile_load(jw[p], shape=(TILE, TILE))
        Jt = wp.tile_transpose(J)
        wp.tile_matmul(Jt, J, h)
        r = wp.tile_load(rw[p], shape=(TILE, 1))
        wp.tile_matmul(Jt, r, g)
        h = wp.tile_diag_add(h, wp.tile_load(prior_h[p], shape=TILE))
        g = g + wp.tile_load(prior_g[p], shape=(TILE, 1))
        wp.tile_store(hess[p], h)
        wp.tile_store(grad[p], g)
    else:
        h = wp.tile_load(hess[p], shape=(TILE, TILE))
        g = wp.tile_load(grad[p], shape=(TILE, 1))
    lp = lam[p]
    e = wp.tile_load(eye, shape=(TILE, TILE))
    a = wp.tile_map(_damp, h, e, wp.tile_full(shape=(TILE, TILE), value=lp, dtype=float))
    L = wp.tile_cholesky(a)
    x = wp.tile_cholesky_solve(L, wp.tile_reshape(g, shape=(TILE,)) * -1.0)
    wp.tile_store(step[p], wp.tile_reshape(x, shape=(TILE, 1)))


class TiledScratch:
    """Per-Data arrays of the tiled solver (allocated once per slot capacity)."""

    def __init__(self, data: Data, model: Model) -> None:
        P, K, D = data.person_capacity, model.keypoint_count, model.dof_count
        if D > TILE or 2 * K > TILE:
            raise ValueError(f"the tiled solver handles ≤ {TILE} DOFs and ≤ {TILE // 2} keypoints (got {D}, {K})")
        dev = data.active.device
        self.owner = data.active
        z = lambda shape: wp.zeros(shape, dtype=float, device=dev)  # noqa: E731
        self.jw, self.rw = z((P, TILE, TILE)), z((P, TILE, 1))
        self.prior_h, self.prior_g = z((P, TILE)), z((P, TILE, 1))
        self.hess, self.grad, self.step = z((P, TILE, TILE)), z((P, TILE, 1)), z((P, TILE, 1))
        self.lam, self.prior_best = z(P), z(P)
        self.accept = wp.zeros(P, dtype=int, device=dev)
        import numpy as np

        self.eye = wp.array(np.eye(TILE, dtype=np.float32), dtype=float, device=dev)


_SCRATCH: dict[int, TiledScratch] = {}


def prepare_tiled(model: Model, data: Data) -> TiledScratch:
    """Allocate (once) the tiled solver's scratch for ``data``. Call it before capturing the solve in a CUDA graph:
    allocations and host copies must not happen inside a capture."""
    key = id(data.active)
    sc = _SCRATCH.get(key)
    if sc is None or sc.jw.shape[0] != data.person_capacity or sc.owner is not data.active:
        sc = _SCRATCH[key] = TiledScratch(data, model)
    return sc


def solve_lm_tiled(model: Model, data: Data, params: SolveParams) -> None:
    """The LM solve of :func:`wtrack.kernels.solve_lm`, block-parallel per person (for GPUs); same outputs."""
    sc = prepare_tiled(model, data)
    dev = data.active.device
    P, K = data.person_capacity, model.keypoint_count
    n = int(params.iterations)
    for it in range(n + 1):
        wp.launch(
            _eval,
            dim=P,
            inputs=[it, n, float(params.w_limit), float(params.w_pose), float(params.lm_lambda),
                    model.joint_parent, model.joint_dof_start, model.joint_dof_count, model.joint_scale_dof,
                    model.dof_kind, model.dof_axis, model.dof_lower, model.dof_upper, model.dof_smooth,
                    model.dof_prior, model.kp_joint, data.active, data.bone_offset, data.kp_offset, data.root_base,
                    data.camera, data.obs_px, data.obs_w, data.sigma, data.sigma_start, data.smooth_w,
                    data.dof_pred, sc.step, data.dof, data.best, data.best_r2, data.kp_r2, sc.lam, sc.prior_best,
                    sc.accept, sc.prior_h, sc.prior_g],
            outputs=[data.joint_pos, data.joint_rot, data.dof_axis_w, data.dof_pivot_w, data.kp_px, data.energy],
            device=dev,
        )  # fmt: skip
        if it == n:
            break
        wp.launch(
            _rows,
            dim=(P, K),
            inputs=[it, n, model.joint_parent, model.joint_dof_start, model.joint_dof_count, model.joint_scale_dof,
                    model.dof_kind, model.kp_joint, data.active, sc.accept, data.kp_offset, data.camera,
                    data.obs_px, data.obs_w, data.sigma, data.sigma_start, data.dof, data.joint_pos,
                    data.joint_rot, data.dof_axis_w, data.dof_pivot_w],
            outputs=[sc.jw, sc.rw],
            device=dev,
        )  # fmt: skip
        wp.launch_tiled(
            _normal_solve,
            dim=[P],
            inputs=[it, n, data.active, sc.accept, sc.lam, sc.jw, sc.rw, sc.prior_h, sc.prior_g, sc.eye, sc.hess,
                    sc.grad, sc.step],
            block_dim=BLOCK,
            device=dev,
        )  # fmt: skip
