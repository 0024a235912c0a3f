"""Batch throughput of the per-frame solve, the same solve in vectorised NumPy/PyTorch, and per-kernel times."""

from __future__ import annotations

import time

import numpy as np
import warp as wp
from wtrack.kernels import make_scratch, solve
from wtrack.kernels import solve_tiled as st
from wtrack.kernels.solve import choose_implementation

from wtrack.batch import BatchTracker
from wtrack.synth import crowd_scene, solve_problem

from .common import device_name, time_fn
from .reference_solver import ReferenceSolver, base_matrices


def _solver(model, data, params, device):
    """A step that restarts the solve from its warm start, and its scratch (allocated outside any capture)."""
    scratch = make_scratch(model, data.person_capacity, device, choose_implementation(model, device, params))
    start = wp.clone(data.dof)

    def step():
        wp.copy(data.dof, start)
        solve(model, data, params, scratch)

    return step, scratch


def _graphed(step, device):
    """On CUDA, ``step`` captured once and replayed; elsewhere ``step`` itself."""
    if not wp.get_device(device).is_cuda:
        return step
    step()
    with wp.ScopedCapture(device=device) as cap:
        step()
    graph = cap.graph
    return lambda: wp.capture_launch(graph)


def bench_batch_solve(device: str, slots_list: list[int], repeat: int = 20) -> list[dict]:
    """Person-frames per second of the batched per-frame solve (all iterations) over many slots."""
    rows = []
    print(f"# batch solve: LM, default iterations, person-frames/s, device {device_name(device)}")
    print(f"{'slots':>8} {'implementation':>15} {'ms/launch':>10} {'person-frames/s':>16}")
    for n in slots_list:
        tr, model, data = solve_problem(n, device)
        step, scratch = _solver(model, data, tr.params, device)
        t = time_fn(_graphed(step, device), repeat if n <= 4096 else max(3, repeat // 4), device)
        rows.append({"slots": n, "ms": t * 1e3, "pf_per_s": n / t, "device": device_name(device)})
        print(f"{n:>8} {scratch.implementation:>15} {t * 1e3:>10.2f} {n / t:>16,.0f}")
    return rows


def bench_reference(device: str, persons: int = 1024, repeat: int = 3) -> dict:
    """The same solve by the vectorised NumPy (and PyTorch, when installed) baseline, against Warp's."""
    tr, model, data = solve_problem(persons, device)
    data.inputs.floor.zero_()  # the baseline has no floor terms: both solve the same energy
    c, skel = tr.config, tr.skeleton
    src = {k: v.numpy() for k, v in data.arrays().items()}
    m = model.arrays
    args = {k: np.asarray(src[f"inputs.{v}"], np.float32) for k, v in (
        ("pred", "dof_pred"), ("obs", "obs_px"), ("w", "obs_w"), ("sigma", "sigma"), ("smooth_w", "smooth_w"),
        ("cam", "camera"), ("bone", "bone_offset"), ("kpoff", "kp_offset"))}  # fmt: skip
    args["base"] = base_matrices(src["inputs.root_base"]).astype(np.float32)
    lim = (m.dof_lower.numpy(), m.dof_upper.numpy())
    step, _ = _solver(model, data, tr.params, device)
    t_warp = time_fn(step, 10, device)
    out = {"persons": persons, "warp_ms": t_warp * 1e3, "device": device_name(device)}
    ref = ReferenceSolver(skel, tr.layout, m.dof_prior.numpy(), m.dof_smooth.numpy(), *lim)
    d0 = src["dof"].astype(np.float32)
    res_np = None

    def np_step():
        nonlocal res_np
        res_np = ref.solve(d0, iterations=c.iterations, w_limit=c.w_limit, **args)

    t_np = time_fn(np_step, repeat, "cpu")
    out["numpy_ms"] = t_np * 1e3
    step()
    wp.synchronize_device(device)
    out["max_dof_diff_numpy"] = float(np.abs(data.dof.numpy() - res_np).max())
    print(f"# the same solve, {persons} persons, {c.iterations} LM iterations ({device_name(device)} for Warp)")
    print(f"  warp   {t_warp * 1e3:9.2f} ms")
    print(f"  numpy  {t_np * 1e3:9.2f} ms  (vectorised, CPU)   warp is {t_np / t_warp:,.1f}x faster")
    try:
        import torch
    except ImportError:
        print("  torch  not installed")
        return out
    tdev = "cuda" if wp.get_device(device).is_cuda and torch.cuda.is_available() else "cpu"
    tref = ReferenceSolver(skel, tr.layout, m.dof_prior.numpy(), m.dof_smooth.numpy(), *lim, xp=torch, device=tdev)
    targs = {k: torch.as_tensor(v, device=tdev) for k, v in args.items()}
    td0 = torch.as_tensor(d0, device=tdev)

    def torch_step():
        tref.solve(td0, iterations=c.iterations, w_limit=c.w_limit, **targs)
        if tdev == "cuda":
            torch.cuda.synchronize()

    t_torch = time_fn(torch_step, repeat, "cpu")
    out["torch_ms"], out["torch_device"] = t_torch * 1e3, tdev
    print(f"  torch  {t_torch * 1e3:9.2f} ms  (vectorised, {tdev})   warp is {t_torch / t_warp:,.1f}x faster")
    return out


def bench_batch_end_to_end(device: str, slots: int, frames: int = 60) -> dict:
    """Person-frames per second of BatchTracker (controllers in Python + one launch per frame)."""
    per = 8
    nseq = max(1, slots // per)
    base = [crowd_scene(per, frames, seed=i) for i in range(min(nseq, 8))]
    seqs = [base[i % len(base)].frames for i in range(nseq)]
    cams = [base[i % len(base)].camera for i in range(nseq)]
    bt = BatchTracker(cams, nseq, None, capacity=per * 2, layout="body25", device=device)
    bt.step([s[0] for s in seqs])
    t = time.perf_counter()
    n = 0
    for f in range(1, frames):
        out = bt.step([s[f] for s in seqs])
        n += sum(len(o) for o in out)
    wp.synchronize_device(device)
    dt = time.perf_counter() - t
    print(
        f"# batch end to end: {nseq} sequences x {per} people ({nseq * per * 2} slots), {frames - 1} frames, "
        f"{device_name(device)}: {n / dt:,.0f} person-frames/s ({dt / (frames - 1) * 1e3:.1f} ms per frame step)"
    )
    return {"sequences": nseq, "pf_per_s": n / dt}


def bench_solve_kernels(device: str, slots_list: list[int], repeat: int = 5) -> None:
    """Median ms of each of the tiled solve's three kernels per LM iteration (where the GPU time goes)."""
    for n in slots_list:
        acc = _tiled_kernel_times(device, n, repeat)
        text = ", ".join(f"{k} {v:.3f}" for k, v in acc.items())
        print(f"# tiled solve kernels, {n} slots, ms per LM iteration ({device_name(device)}): {text}")


def _tiled_kernel_times(device: str, n: int, repeat: int) -> dict:
    tr, model, data = solve_problem(n, device)
    scratch = make_scratch(model, n, device, "tiled")
    solve(model, data, tr.params, scratch)  # load the modules
    names = {
        st.prior_sum_kernel: "learned prior sums",
        st.evaluate_kernel: "evaluate (FK, cost, acceptance)",
        st.weighted_rows_kernel: "weighted Jacobian rows",
        st.normal_solve_kernel: "normal equations + Cholesky",
    }
    acc: dict[str, list[float]] = {k: [] for k in names.values()}
    orig_launch, orig_tiled = wp.launch, wp.launch_tiled

    def timed(orig):
        def launch(kernel, *a, **k):
            wp.synchronize_device(device)
            t = time.perf_counter()
            orig(kernel, *a, **k)
            wp.synchronize_device(device)
            acc[names[kernel]].append((time.perf_counter() - t) * 1e3)

        return launch

    wp.launch, wp.launch_tiled = timed(orig_launch), timed(orig_tiled)
    try:
        for _ in range(repeat):
            solve(model, data, tr.params, scratch)
    finally:
        wp.launch, wp.launch_tiled = orig_launch, orig_tiled
    iters = tr.params.iterations
    return {k: float(np.median(v)) * (len(v) / repeat) / iters for k, v in acc.items()}
