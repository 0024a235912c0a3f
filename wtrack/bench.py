"""Benchmarks (timings live here, never in tests).

    python -m wtrack.bench kernels [--device cpu|cuda] [--persons 1,8,64,1024]
    python -m wtrack.bench tracker [--persons 1,4,8,16] [--frames 200]
    python -m wtrack.bench export [--persons 8] [--frames 3000]
    python -m wtrack.bench speed [--device cuda] [--slots 1024,65536]    (also: python -m wtrack.bench)

Every figure printed names the device it ran on.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import warp as wp


def _device_name(device: str) -> str:
    d = wp.get_device(device)
    if d.is_cpu:
        return f"cpu ({platform.processor() or platform.machine()}, {_cpu_count()} cores)"
    return f"{d.alias} ({d.name})"


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _random_batch(persons: int, layout: str, device: str, seed: int = 0):
    from .skeleton import load_skeleton
    from .slots import allocate, build_model, person_offsets

    skel = load_skeleton()
    rng = np.random.default_rng(seed)
    model = build_model(skel, layout, device=device)
    data = allocate(model, persons, device=device)
    heights = rng.uniform(1.5, 1.95, persons)
    bones, kps = person_offsets(skel, layout, heights)
    dof = rng.uniform(np.maximum(skel.dof_lower, -0.4), np.minimum(skel.dof_upper, 0.4), (persons, skel.dof_count))
    dof[:, 0:3] = np.stack(
        [rng.uniform(-1, 1, persons), rng.uniform(-0.3, 0.3, persons), rng.uniform(3, 6, persons)], 1
    )
    data.bone_offset.assign(bones.astype(np.float32))
    data.kp_offset.assign(kps.astype(np.float32))
    data.root_base.assign(np.tile(np.array([1, 0, 0, 0], np.float32), (persons, 1)))
    data.camera.assign(np.tile(np.array([1000, 1000, 640, 360], np.float32), (persons, 1)))
    data.dof.assign(dof.astype(np.float32))
    data.active.fill_(1)
    return skel, model, data


def _time(fn, repeat: int, device: str) -> float:
    """Median seconds per call of fn over ``repeat`` calls (after one warm-up)."""
    fn()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def bench_kernels(device: str, persons: list[int], layout: str = "body25") -> list[dict]:
    """ms for FK + projection + residual Jacobian per batch, and persons per second."""
    from .kernels import forward_kinematics, project_keypoints, residual_jacobian

    rows = []
    print(f"# kernels: FK + projection + Jacobian, layout {layout}, device {_device_name(device)}")
    print(f"{'persons':>8} {'ms/batch':>10} {'persons/s':>14}")
    for n in persons:
        _, model, data = _random_batch(n, layout, device)
        jac = wp.zeros((n, 2 * model.keypoint_count, model.dof_count), dtype=float, device=device)

        def step(model=model, data=data, jac=jac):
            forward_kinematics(model, data)
            project_keypoints(model, data)
            residual_jacobian(model, data, jac)

        repeat = max(5, min(200, 20000 // n))
        t = _time(step, repeat, device)
        rows.append({"persons": n, "ms": t * 1e3, "persons_per_s": n / t, "device": _device_name(device)})
        print(f"{n:>8} {t * 1e3:>10.3f} {n / t:>14,.0f}")
    return rows


def bench_export(persons: int, frames: int, out_dir: str | None = None) -> dict:
    """Seconds to write USD (.usdc and .usda), BVH and JSON for ``persons`` tracks of ``frames`` frames."""
    import tempfile
    from pathlib import Path

    from .export import to_bvh, to_json, to_usd
    from .record import Recording, Track
    from .skeleton import load_skeleton
    from .synth import default_camera

    skel = load_skeleton()
    rng = np.random.default_rng(0)
    rec = Recording(skel, default_camera(), 30.0, "body25")
    rec.frame_indices = list(range(frames))
    for i in range(persons):
        t = Track(i, 1.7, np.array([1.0, 0, 0, 0]))
        dof = rng.uniform(np.maximum(skel.dof_lower, -0.4), np.minimum(skel.dof_upper, 0.4), (frames, skel.dof_count))
        dof[:, :3] = [0.0, 0.0, 5.0]
        t.frames, t.dof = list(range(frames)), list(dof)
        t.joints_cam = list(np.zeros((frames, skel.joint_count, 3)))
        t.keypoints_2d = list(np.zeros((frames, 25, 2)))
        t.status, t.confidence = ["tracked"] * frames, [1.0] * frames
        rec.tracks[i] = t
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(out_dir or tmp)
        for name, fn in (
            ("usdc", lambda: to_usd(rec, d / "bench.usdc")),
            ("usda", lambda: to_usd(rec, d / "bench.usda")),
            ("bvh", lambda: to_bvh(rec, d / "bvh")),
            ("json", lambda: to_json(rec, d / "bench.json")),
        ):
            t = time.perf_counter()
            fn()
            rows[name] = time.perf_counter() - t
    print(f"# export: {persons} persons x {frames} frames, {_device_name('cpu')}")
    for k, v in rows.items():
        print(f"{k:>6} {v:8.2f} s")
    return rows


def _solve_problem(slots: int, device: str, seed: int = 0):
    """A tracker's real per-frame solve (8 tracked people, BODY_25) replicated into ``slots`` person slots."""
    from .kernels.types import data_arrays
    from .slots import allocate
    from .tracker import Tracker
    from .tracker_bench import crowd

    scene = crowd(8, 25, seed=seed)
    tr = Tracker(scene.camera, None, layout="body25", device="cpu")
    for det in scene.frames[:-1]:
        tr.update(det)
    tr._begin(scene.frames[-1])
    tr._launch_predict()
    tr._middle()  # the solve's inputs of the last frame, uploaded but not solved
    src = {k: v.numpy() for k, v in data_arrays(tr.data).items()}
    used = np.nonzero(src["active"] > 0)[0]
    reps = np.resize(used, slots)
    data = allocate(tr.model, slots, device=device)
    for name, arr in data_arrays(data).items():
        arr.assign(src[name][reps])
    model = tr.model if device == "cpu" else _model_on(tr, device)
    return tr, model, data, {k: src[k][reps] for k in src}


def _model_on(tr, device):
    from .slots import build_model

    c = tr.config
    return build_model(tr.skeleton, tr.layout, smooth_translation_scale=c.smooth_translation_scale,
                       smooth_scale_step=c.smooth_scale_step, w_pose=c.w_pose, scale_prior_sd=c.scale_prior_sd,
                       adapt_segments=c.adapt_segments, device=device)  # fmt: skip


def bench_batch_solve(device: str, slots_list: list[int], repeat: int = 20) -> list[dict]:
    """Person-frames per second of the batched per-frame solve (all iterations) over many slots."""
    from .tracker import pick_solver

    rows = []
    print(f"# batch solve: LM, default iterations, person-frames/s, device {_device_name(device)}")
    print(f"{'slots':>8} {'ms/launch':>10} {'person-frames/s':>16}")
    for n in slots_list:
        tr, model, data, _ = _solve_problem(n, device)
        start = wp.clone(data.dof)

        solve = pick_solver(tr.config, model, wp.get_device(device))

        def step(model=model, data=data, start=start, params=tr.params, solve=solve):
            wp.copy(data.dof, start)
            solve(model, data, params)

        fn = step
        if wp.get_device(device).is_cuda:
            step()
            with wp.ScopedCapture(device=device) as cap:
                step()
            graph = cap.graph

            def fn(graph=graph):
                wp.capture_launch(graph)

        t = _time(fn, repeat if n <= 4096 else max(3, repeat // 4), device)
        rows.append({"slots": n, "ms": t * 1e3, "pf_per_s": n / t, "device": _device_name(device)})
        print(f"{n:>8} {t * 1e3:>10.2f} {n / t:>16,.0f}")
    return rows


def bench_reference(device: str, persons: int = 1024, repeat: int = 3) -> dict:
    """The same solve by the vectorised NumPy (and PyTorch, when installed) implementation, against Warp's."""
    from .bench_reference import ReferenceSolver, base_matrices
    from .skeleton import DOF_SCALE
    from .slots import pose_prior_weights, smooth_weights
    from .tracker import pick_solver

    tr, model, data, src = _solve_problem(persons, device)
    c = tr.config
    skel = tr.skeleton
    scale = skel.dof_kind == DOF_SCALE
    prior = c.w_pose * pose_prior_weights(skel) + np.where(scale, 1 / c.scale_prior_sd**2, 0.0)
    smooth = smooth_weights(skel, c.smooth_translation_scale, c.smooth_scale_step)
    args = dict(pred=src["dof_pred"], obs=src["obs_px"], w=src["obs_w"], sigma=src["sigma"],
                smooth_w=src["smooth_w"], cam=src["camera"], bone=src["bone_offset"], kpoff=src["kp_offset"],
                base=base_matrices(src["root_base"]))  # fmt: skip
    start = wp.clone(data.dof)
    solve = pick_solver(tr.config, model, wp.get_device(device))

    def warp_step():
        wp.copy(data.dof, start)
        solve(model, data, tr.params)

    t_warp = _time(warp_step, 10, device)
    out = {"persons": persons, "warp_ms": t_warp * 1e3, "device": _device_name(device)}
    ref = ReferenceSolver(skel, tr.layout, prior, smooth, skel.dof_lower, skel.dof_upper)
    a32 = {k: np.asarray(v, np.float32) for k, v in args.items()}
    d0 = src["dof"].astype(np.float32)
    res_np = None

    def np_step():
        nonlocal res_np
        res_np = ref.solve(d0, iterations=c.iterations, w_limit=c.w_limit, **a32)

    t_np = _time(np_step, repeat, "cpu")
    out["numpy_ms"] = t_np * 1e3
    warp_step()
    wp.synchronize_device(device)
    out["max_dof_diff_numpy"] = float(np.abs(data.dof.numpy()[:, : skel.dof_count] - res_np).max())
    print(f"# the same solve, {persons} persons, {c.iterations} LM iterations ({_device_name(device)} for Warp)")
    print(f"  warp   {t_warp * 1e3:9.2f} ms")
    print(f"  numpy  {t_np * 1e3:9.2f} ms  (vectorised, CPU)   warp is {t_np / t_warp:,.1f}x faster")
    try:
        import torch
    except ImportError:
        print("  torch  not installed")
        return out
    tdev = "cuda" if wp.get_device(device).is_cuda and torch.cuda.is_available() else "cpu"
    tref = ReferenceSolver(skel, tr.layout, prior, smooth, skel.dof_lower, skel.dof_upper, xp=torch, device=tdev)
    targs = {k: torch.as_tensor(v, device=tdev) for k, v in a32.items()}
    td0 = torch.as_tensor(d0, device=tdev)

    def torch_step():
        tref.solve(td0, iterations=c.iterations, w_limit=c.w_limit, **targs)
        if tdev == "cuda":
            torch.cuda.synchronize()

    t_torch = _time(torch_step, repeat, "cpu")
    out["torch_ms"], out["torch_device"] = t_torch * 1e3, tdev
    print(f"  torch  {t_torch * 1e3:9.2f} ms  (vectorised, {tdev})   warp is {t_torch / t_warp:,.1f}x faster")
    return out


def bench_speed(device: str, slots: list[int]) -> None:
    """Everything issue 'Speed' asks for, on one device."""
    from .tracker_bench import bench_tracker

    bench_tracker(device, [1, 8, 32], 120)
    bench_batch_solve(device, slots)
    bench_batch_end_to_end(device, 1024)
    bench_reference(device, 1024)


def bench_batch_end_to_end(device: str, slots: int, frames: int = 60) -> dict:
    """Person-frames per second of BatchTracker (controllers in Python + one launch per frame)."""
    from .batch import BatchTracker
    from .tracker_bench import crowd

    per = 8
    nseq = max(1, slots // per)
    base = [crowd(per, frames, seed=i) for i in range(min(nseq, 8))]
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
        f"{_device_name(device)}: {n / dt:,.0f} person-frames/s ({dt / (frames - 1) * 1e3:.1f} ms per frame step)"
    )
    return {"sequences": nseq, "pf_per_s": n / dt}


def bench_solve_kernels(device: str, slots_list: list[int], repeat: int = 5) -> None:
    """Median ms of each of the tiled solve's three kernels per LM iteration (where the GPU time goes)."""
    for n in slots_list:
        acc = _tiled_kernel_times(device, n, repeat)
        text = ", ".join(f"{k} {v:.3f}" for k, v in acc.items())
        print(f"# tiled solve kernels, {n} slots, ms per LM iteration ({_device_name(device)}): {text}")


def _tiled_kernel_times(device: str, n: int, repeat: int) -> dict:
    from .kernels import solve_tiled as st

    tr, model, data, _ = _solve_problem(n, device)
    st.prepare_tiled(model, data)
    st.solve_lm_tiled(model, data, tr.params)  # load the modules
    names = ("eval (FK, residuals, acceptance)", "rows (weighted Jacobian)", "normal equations + Cholesky")
    acc: dict[str, list[float]] = {k: [] for k in names}
    orig_launch, orig_tiled = wp.launch, wp.launch_tiled

    def timed(name, fn, *a, **k):
        wp.synchronize_device(device)
        t = time.perf_counter()
        fn(*a, **k)
        wp.synchronize_device(device)
        acc[name].append((time.perf_counter() - t) * 1e3)

    def launch(kernel, *a, **k):
        timed(names[0] if kernel is st._eval else names[1], orig_launch, kernel, *a, **k)

    def launch_tiled(kernel, *a, **k):
        timed(names[2], orig_tiled, kernel, *a, **k)

    wp.launch, wp.launch_tiled = launch, launch_tiled
    try:
        for _ in range(repeat):
            st.solve_lm_tiled(model, data, tr.params)
    finally:
        wp.launch, wp.launch_tiled = orig_launch, orig_tiled
    iters = tr.params.iterations
    return {k: float(np.median(v)) * (len(v) / repeat) / iters for k, v in acc.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wtrack.bench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what")
    sp = sub.add_parser("speed", help="online ms/frame, batch throughput and the NumPy/PyTorch ratio")
    sp.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    sp.add_argument("--slots", default="1024,65536")
    k = sub.add_parser("kernels", help="FK + projection + Jacobian throughput")
    k.add_argument("--device", default="cpu")
    k.add_argument("--persons", default="1,8,64,1024")
    k.add_argument("--layout", default="body25")
    t = sub.add_parser("tracker", help="ms per Tracker.update() on synthetic scenes")
    t.add_argument("--device", default="cpu")
    t.add_argument("--persons", default="1,4,8,16")
    t.add_argument("--frames", type=int, default=150)
    pk = sub.add_parser("solve-kernels", help="ms per kernel of the tiled (GPU) solve")
    pk.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    pk.add_argument("--slots", default="32,65536")
    e = sub.add_parser("export", help="seconds to export USD/BVH/JSON")
    e.add_argument("--persons", default="8")
    e.add_argument("--frames", type=int, default=3000)
    args = parser.parse_args(argv)
    if args.what is None:
        args = parser.parse_args(["speed"] + (argv or []))
    wp.init()
    persons = [int(x) for x in str(getattr(args, "persons", "1")).split(",") if x]
    if args.what == "kernels":
        bench_kernels(args.device, persons, args.layout)
    elif args.what == "tracker":
        from .tracker_bench import bench_tracker

        bench_tracker(args.device, persons, args.frames)
    elif args.what == "solve-kernels":
        bench_solve_kernels(args.device, [int(x) for x in args.slots.split(",")])
    elif args.what == "speed":
        bench_speed(args.device, [int(x) for x in args.slots.split(",")])
    elif args.what == "export":
        bench_export(persons[0], args.frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
