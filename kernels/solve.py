"""The per-frame solve of Eq. 1 for every active person: one entry, :func:`solve`, over two implementations.

Both minimise the cost F of :mod:`.energy` with the iteration of :mod:`.lm` (step acceptance, bounded damping):

* ``"thread"``: one thread per person runs every iteration inside one launch — normal equations on the keypoint
  chains, a per-thread Cholesky (LM) or a Jacobi-preconditioned step (the paper's gradient ascent). Best on CPUs.
* ``"tiled"``: three launches per iteration, the normal equations and the factorisation by one tile block per
  person (:mod:`.solve_tiled`). Best on GPUs; LM only; skeletons up to 64 DOFs and 32 keypoints.

:func:`choose_implementation` picks one from the device and the problem size; the caller owns the scratch
(:func:`make_scratch`), so it is freed with its owner and allocated before any CUDA-graph capture.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import warp as wp

from .energy import normal_equations, prior_component
from .fk import fk_person, forward_kinematics
from .lm import DAMPING_ABS, lm_converged, lm_evaluate, lm_finish, person_iterations
from .solve_tiled import (
    BLOCK,
    TILE,
    add_diagonal_kernel,
    evaluate_kernel,
    normal_solve_kernel,
    prior_sum_kernel,
    weighted_rows_kernel,
)
from .types import Data, Kinematics, LMScratch, Model, ModelArrays, PersonInputs, SolveParams

wp.set_module_options({"enable_backward": False})

IMPLEMENTATIONS = ("thread", "tiled")


@dataclass
class SolveScratch:
    """The solver's scratch for ``capacity`` person slots, made for one implementation (see :func:`make_scratch`)."""

    implementation: str
    arrays: LMScratch

    @property
    def capacity(self) -> int:
        return self.arrays.lam.shape[0]


def choose_implementation(model: Model, device: wp.context.Devicelike, params: SolveParams) -> str:
    """``"tiled"`` for LM on a CUDA device when the skeleton fits the tiles, else ``"thread"``."""
    dev = wp.get_device(device)
    fits = model.dof_count <= TILE and 2 * model.keypoint_count + model.contact_count <= TILE
    return "tiled" if params.method == "lm" and dev.is_cuda and fits else "thread"


def make_scratch(model: Model, capacity: int, device: wp.context.Devicelike, implementation: str) -> SolveScratch:
    """Allocate the scratch of ``implementation`` for ``capacity`` slots on ``device``."""
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(f"implementation must be one of {IMPLEMENTATIONS}, got {implementation!r}")
    P, D, K, C = capacity, model.dof_count, model.keypoint_count, model.chain_length
    tiled = implementation == "tiled"
    if tiled and (D > TILE or 2 * K + model.contact_count > TILE):
        raise ValueError(f"the tiled solver handles ≤ {TILE} DOFs and ≤ {TILE} residual rows (got {D} DOFs, "
                         f"{2 * K + model.contact_count} rows)")  # fmt: skip
    T = TILE if tiled else D
    Pt = P if tiled else 0  # arrays only the tiled implementation uses
    z = lambda shape, dtype=float: wp.zeros(shape, dtype=dtype, device=device)  # noqa: E731
    s = LMScratch()
    s.best, s.step, s.grad = z((P, D)), z((P, T)), z((P, T))
    s.prior_k = z(P, int)
    s.prior_cost = z((Pt, max(int(model.arrays.prior_const.shape[0]), 1)))
    s.hess = z((P, T, T))
    s.chol = z((0 if tiled else P, T, T))
    s.rows = z((P, C), wp.vec2)
    s.kp_r2, s.best_r2 = z((P, K)), z((P, K))
    s.lam, s.prior_best, s.sigma_lin = z(P), z(P), z(P)
    s.accept, s.ran = z(P, int), z(P, int)
    s.jw, s.rw = z((Pt, T, T)), z((Pt, T))
    s.prior_h, s.prior_g = z((Pt, T)), z((Pt, T))
    s.hdiag = z((Pt, T))
    # With tiles, persons without a learned-prior component load an all-zero one (no branch around a tile load).
    prec = np.zeros((0, T, T), np.float32)
    if tiled:
        prec = np.concatenate([model.arrays.prior_prec.numpy(), np.zeros((1, T, T), np.float32)])
    s.prior_prec = wp.array(prec, dtype=float, device=device)
    s.prior_diag = wp.array(np.ascontiguousarray(np.einsum("kii->ki", prec)), dtype=float, device=device)
    return SolveScratch(implementation, s)


@wp.func
def _row_dot(L: wp.array2d(dtype=float), i: int, j: int, n: int) -> float:
    """Σ_{k<n} L[i, k]·L[j, k] with eight partial sums: one running sum waits on each addition in turn, and the
    factorisation ran 2.5× slower on the CPU that way (63 DOFs: 63 against 25 µs per person)."""
    # Dynamic Warp variables (float(...), int(...)): a bare literal would be a constant inside the loop.
    s0 = float(0.0)  # noqa: UP018
    s1 = float(0.0)  # noqa: UP018
    s2 = float(0.0)  # noqa: UP018
    s3 = float(0.0)  # noqa: UP018
    s4 = float(0.0)  # noqa: UP018
    s5 = float(0.0)  # noqa: UP018
    s6 = float(0.0)  # noqa: UP018
    s7 = float(0.0)  # noqa: UP018
    k = int(0)  # noqa: UP018
    while k + 8 <= n:
        s0 += L[i, k] * L[j, k]
        s1 += L[i, k + 1] * L[j, k + 1]
        s2 += L[i, k + 2] * L[j, k + 2]
        s3 += L[i, k + 3] * L[j, k + 3]
        s4 += L[i, k + 4] * L[j, k + 4]
        s5 += L[i, k + 5] * L[j, k + 5]
        s6 += L[i, k + 6] * L[j, k + 6]
        s7 += L[i, k + 7] * L[j, k + 7]
        k += 8
    while k < n:
        s0 += L[i, k] * L[j, k]
        k += 1
    return ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))


@wp.func
def _solve_damped(p: int, D: int, sc: LMScratch):
    """step = −(H + λ·diag H + ε·I)⁻¹ g by a Cholesky factorisation of person p's system (lower triangle of H)."""
    lam = sc.lam[p]
    L = sc.chol[p]
    for i in range(D):
        for j in range(i + 1):
            s = sc.hess[p, i, j]
            if i == j:
                s = s * (1.0 + lam) + DAMPING_ABS
            s -= _row_dot(L, i, j, j)
            if i == j:
                L[i, i] = wp.sqrt(wp.max(s, 1.0e-12))
            else:
                L[i, j] = s / L[j, j]
    for i in range(D):
        s = -sc.grad[p, i]
        for k in range(i):
            s -= L[i, k] * sc.step[p, k]
        sc.step[p, i] = s / L[i, i]
    for ii in range(D):
        i = D - 1 - ii
        s = sc.step[p, i]
        for k in range(i + 1, D):
            s -= L[k, i] * sc.step[p, k]
        sc.step[p, i] = s / L[i, i]


@wp.kernel
def _solve_thread(use_lm: int, iterations: int, lm_lambda: float, w_limit: float, w_pose: float, w_floor: float,
                  w_contact: float, ga_step: float, model: ModelArrays, inputs_in: PersonInputs,
                  dof_out: wp.array2d(dtype=float), kin_out: Kinematics, sc: LMScratch,
                  kp_px_out: wp.array2d(dtype=wp.vec2), energy_out: wp.array(dtype=float), first: int):  # fmt: skip
    p = first + wp.tid()  # launched over slots [first, first + dim) (CPU: one launch per core)
    if inputs_in.active[p] == 0:
        return
    D = dof_out.shape[1]
    n = person_iterations(p, iterations, inputs_in)
    for it in range(n + 1):
        sc.ran[p] = it
        accept = lm_evaluate(p, it, n, use_lm, lm_lambda, w_limit, w_pose, w_floor, w_contact, model, inputs_in,
                             dof_out, kin_out, sc, 0)  # fmt: skip
        if it == n:
            break
        if use_lm != 0 and lm_converged(p, it, n, accept, D, sc) != 0:
            break
        if accept != 0:
            normal_equations(p, sc.sigma_lin[p], model, inputs_in, dof_out, kin_out, w_limit, w_pose, w_floor,
                             w_contact, sc.prior_k[p], sc.rows, sc.hess, sc.grad)  # fmt: skip
        if use_lm != 0:
            _solve_damped(p, D, sc)
        else:
            for d in range(D):
                sc.step[p, d] = -ga_step * sc.grad[p, d] / (sc.hess[p, d, d] + DAMPING_ABS)
    lm_finish(p, model, inputs_in, dof_out, kin_out, sc, kp_px_out, energy_out)


@wp.kernel
def _linearize_thread(w_limit: float, w_pose: float, w_floor: float, w_contact: float, model: ModelArrays,
                      inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float), kin_out: Kinematics,
                      sc: LMScratch):  # fmt: skip
    p = wp.tid()
    if inputs_in.active[p] == 0:
        return
    fk_person(p, model, inputs_in, dof_in, kin_out)
    k = int(prior_component(p, model, dof_in, -1)[0])
    sc.prior_k[p] = k
    normal_equations(p, inputs_in.sigma[p], model, inputs_in, dof_in, kin_out, w_limit, w_pose, w_floor, w_contact,
                     k, sc.rows, sc.hess, sc.grad)  # fmt: skip


@wp.kernel
def _prior_component_kernel(model: ModelArrays, dof_in: wp.array2d(dtype=float), prior_k_out: wp.array(dtype=int)):
    p = wp.tid()
    prior_k_out[p] = int(prior_component(p, model, dof_in, -1)[0])


def _check(model: Model, data: Data, scratch: SolveScratch) -> None:
    if scratch.capacity != data.person_capacity:
        raise ValueError(f"scratch holds {scratch.capacity} slots, data {data.person_capacity}: make_scratch again")
    if scratch.arrays.rows.shape[1] != model.chain_length or scratch.arrays.best.shape[1] != model.dof_count:
        raise ValueError("the scratch was made for another model")


def solve(model: Model, data: Data, params: SolveParams, scratch: SolveScratch) -> None:
    """Solve Eq. 1 for every active person, warm-started from ``data.dof``; ``params.iterations`` iterations.

    Leaves the solution in ``data.dof``, its FK in ``data.kin``, the reprojection in ``data.kp_px`` [px] and E in
    ``data.energy``. Gradient ascent always runs per thread; LM runs on ``scratch.implementation``.
    """
    _check(model, data, scratch)
    P, n, dev = data.person_capacity, int(params.iterations), data.device
    lm_args = [float(params.lm_lambda), *_weights(params)]
    outputs = [data.dof, data.kin, scratch.arrays, data.kp_px, data.energy]
    if params.method == "gradient" or scratch.implementation == "thread":
        inputs = [int(params.method == "lm"), n, *lm_args, float(params.step), model.arrays, data.inputs]
        ranges = _cpu_ranges(data) if wp.get_device(dev).is_cpu else [(0, P)]
        if len(ranges) == 1:
            wp.launch(_solve_thread, dim=P, inputs=inputs, outputs=[*outputs, 0], device=dev)
            return
        # Warp runs a CPU launch on one core; persons are independent, so each core takes a share of the active
        # slots (ctypes releases the interpreter lock during the launch). The module is loaded (compiled on a
        # first run) here, before the threads launch, so that they never load it at once.
        key = wp.get_device(dev).alias
        if key not in _LOADED:
            wp.load_module(_solve_thread.module, device=dev)
            _LOADED.add(key)
        jobs = [_pool().submit(wp.launch, _solve_thread, dim=b - a, inputs=inputs, outputs=[*outputs, a], device=dev)
                for a, b in ranges[1:]]  # fmt: skip
        a, b = ranges[0]
        wp.launch(_solve_thread, dim=b - a, inputs=inputs, outputs=[*outputs, a], device=dev)
        for job in jobs:
            job.result()
        return
    n_prior = int(model.arrays.prior_dof.shape[0]) if model.arrays.prior_const.shape[0] > 0 else 0
    for it in range(n + 1):
        if n_prior:
            wp.launch(prior_sum_kernel, dim=(P, n_prior), inputs=[it, model.arrays, data.inputs, data.dof],
                      outputs=[scratch.arrays], device=dev)  # fmt: skip
        wp.launch(evaluate_kernel, dim=P, inputs=[it, n, *lm_args, model.arrays, data.inputs], outputs=outputs,
                  device=dev)  # fmt: skip
        if it == n:
            break
        _tiled_linearize(model, data, params, scratch)


CPU_MIN_PER_THREAD = 4
"""Active persons per extra CPU thread below which the solve stays on one core (a thread hand-off costs ~50 µs)."""
_POOL: ThreadPoolExecutor | None = None
_LOADED: set[str] = set()
"""Devices on which this module's kernels were loaded before a threaded launch."""


def cpu_threads() -> int:
    """Cores the CPU solve may use: ``WTRACK_CPU_THREADS`` when set, else the cores this process may run on."""
    env = os.environ.get("WTRACK_CPU_THREADS", "")
    if env.strip().isdigit() and int(env) > 0:
        return int(env)
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _pool() -> ThreadPoolExecutor:
    global _POOL
    if _POOL is None:
        _POOL = ThreadPoolExecutor(max(cpu_threads() - 1, 1), thread_name_prefix="wtrack-solve")
    return _POOL


def _cpu_ranges(data: Data) -> list[tuple[int, int]]:
    """Slot ranges [first, end) holding about equal numbers of active persons, one per CPU thread used."""
    P = data.person_capacity
    active = np.flatnonzero(data.inputs.active.numpy())  # a view on the CPU: no copy
    threads = min(cpu_threads(), len(active) // CPU_MIN_PER_THREAD)
    if threads <= 1:
        return [(0, P)]
    cuts = [0, *(int(active[len(active) * i // threads]) for i in range(1, threads)), P]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]


def _weights(params: SolveParams) -> list[float]:
    """The energy's term weights in kernel argument order: w_L, w_P, w_F, w_C."""
    return [float(params.w_limit), float(params.w_pose), float(params.w_floor), float(params.w_contact)]


def _tiled_linearize(model: Model, data: Data, params: SolveParams, scratch: SolveScratch) -> None:
    dev = data.device
    wp.launch(weighted_rows_kernel, dim=(data.person_capacity, model.keypoint_count + model.dof_count),
              inputs=[*_weights(params), model.arrays, data.inputs, data.dof, data.kin],
              outputs=[scratch.arrays], device=dev)  # fmt: skip
    sc = scratch.arrays
    wp.launch_tiled(normal_solve_kernel, dim=[data.person_capacity],
                    inputs=[data.inputs.active, sc.accept, sc.lam, sc.jw, sc.rw, sc.prior_h, sc.prior_g, sc.prior_k,
                            sc.prior_prec, sc.prior_diag],
                    outputs=[sc.hess, sc.hdiag, sc.grad, sc.step], block_dim=BLOCK, device=dev)  # fmt: skip


def linearize(model: Model, data: Data, params: SolveParams, scratch: SolveScratch) -> None:
    """The linear system the solver builds at ``data.dof`` and σ = ``data.inputs.sigma``, by its implementation.

    Runs FK, then writes g = ½∇F into ``scratch.arrays.grad`` ([P, T], first D entries) and the Gauss–Newton
    matrix H into ``scratch.arrays.hess`` ([P, T, T]; lower triangle per thread, full with tiles). This is what
    every solver iteration computes (tests check it against finite differences).
    """
    _check(model, data, scratch)
    sc = scratch.arrays
    if scratch.implementation == "thread":
        wp.launch(_linearize_thread, dim=data.person_capacity,
                  inputs=[*_weights(params), model.arrays, data.inputs, data.dof],
                  outputs=[data.kin, sc], device=data.device)  # fmt: skip
        return
    forward_kinematics(model, data)
    wp.launch(_prior_component_kernel, dim=data.person_capacity, inputs=[model.arrays, data.dof],
              outputs=[sc.prior_k], device=data.device)  # fmt: skip
    wp.copy(sc.sigma_lin, data.inputs.sigma)
    sc.accept.fill_(1)
    _tiled_linearize(model, data, params, scratch)
    # The solve keeps the DOF terms' diagonal apart from hess (it adds them with the damping); H holds them.
    wp.launch(add_diagonal_kernel, dim=(data.person_capacity, sc.prior_h.shape[1]), inputs=[sc.prior_h],
              outputs=[sc.hess], device=data.device)  # fmt: skip
