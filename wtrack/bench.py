"""Benchmarks (timings live here, never in tests).

    python -m wtrack.bench kernels [--device cpu|cuda] [--persons 1,8,64,1024]
    python -m wtrack.bench tracker [--persons 1,4,8,16] [--frames 200]
    python -m wtrack.bench export [--persons 8] [--frames 3000]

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wtrack.bench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    k = sub.add_parser("kernels", help="FK + projection + Jacobian throughput")
    k.add_argument("--device", default="cpu")
    k.add_argument("--persons", default="1,8,64,1024")
    k.add_argument("--layout", default="body25")
    t = sub.add_parser("tracker", help="ms per Tracker.update() on synthetic scenes")
    t.add_argument("--device", default="cpu")
    t.add_argument("--persons", default="1,4,8,16")
    t.add_argument("--frames", type=int, default=150)
    e = sub.add_parser("export", help="seconds to export USD/BVH/JSON")
    e.add_argument("--persons", default="8")
    e.add_argument("--frames", type=int, default=3000)
    args = parser.parse_args(argv)
    wp.init()
    persons = [int(x) for x in str(args.persons).split(",") if x]
    if args.what == "kernels":
        bench_kernels(args.device, persons, args.layout)
    elif args.what == "tracker":
        from .tracker_bench import bench_tracker

        bench_tracker(args.device, persons, args.frames)
    elif args.what == "export":
        bench_export(persons[0], args.frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
