"""Benchmark of Tracker.update() on synthetic scenes: ms per frame for several person counts."""

from __future__ import annotations

import time

import numpy as np

from .config import TrackerConfig
from .synth import PersonSpec, make_scene
from .tracker import Tracker


def crowd(persons: int, frames: int, seed: int = 0, noise_px: float = 1.5):
    """``persons`` people walking back and forth across a 6 m wide, 4-9 m deep floor, all in view."""
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(persons):
        y = 4.0 + 5.0 * (i + 0.5) / max(persons, 1)
        x0 = rng.uniform(-1.5, 1.5)
        specs.append(PersonSpec(rng.uniform(1.55, 1.95), (x0, y), (-x0, y + rng.uniform(-0.5, 0.5)), phase=i))
    return make_scene(specs, frames, layout="body25", noise_px=noise_px, seed=seed)


def bench_tracker(
    device: str, persons: list[int], frames: int = 150, config: TrackerConfig | None = None
) -> list[dict]:
    """Print and return median ms per update() (after the first 10 frames) per person count."""
    import warp as wp

    from .bench import _device_name

    cfg = config or TrackerConfig()
    print(f"# tracker: ms per update(), solver {cfg.solver.value}, {cfg.iterations} iterations, layout body25, "
          f"device {_device_name(device)}")  # fmt: skip
    print(f"{'persons':>8} {'frames':>7} {'median ms':>10} {'p90 ms':>8} {'tracked':>8}")
    rows = []
    for n in persons:
        scene = crowd(n, frames, seed=n)
        tr = Tracker(scene.camera, cfg, layout="body25", device=device)
        times, tracked = [], []
        for det in scene.frames:
            t = time.perf_counter()
            states = tr.update(det)
            wp.synchronize_device(device)
            times.append(time.perf_counter() - t)
            tracked.append(sum(s.detection >= 0 for s in states))
        t_ms = np.array(times[10:]) * 1e3
        phases = _phase_profile(tr, scene.frames[-20:], device) if n == max(persons) else None
        row = {
            "persons": n,
            "frames": frames,
            "median_ms": float(np.median(t_ms)),
            "p90_ms": float(np.percentile(t_ms, 90)),
            "tracked": float(np.mean(tracked[10:])),
            "iterations": cfg.iterations,
            "device": _device_name(device),
        }
        rows.append(row)
        print(f"{n:>8} {frames:>7} {row['median_ms']:>10.2f} {row['p90_ms']:>8.2f} {row['tracked']:>8.1f}")
        if phases:
            text = ", ".join(f"{k} {v:.2f}" for k, v in phases.items())
            print(f"         where the time goes at {n} persons (median ms): {text}")
    return rows


def _phase_profile(tr: Tracker, frames, device: str) -> dict:
    """Median ms of the host phases and the two (graph) launches of update(), synchronising after each."""
    import warp as wp

    names = ("begin (host, uploads)", "predict launch", "middle (association, uploads)", "solve launch",
             "end (readback, states)")  # fmt: skip
    acc: dict[str, list[float]] = {k: [] for k in names}
    for det in frames:
        steps = (lambda det=det: tr._begin(det), tr._launch_predict, tr._middle, tr._launch_solve, tr._end)
        for name, fn in zip(names, steps, strict=True):
            t = time.perf_counter()
            fn()
            wp.synchronize_device(device)
            acc[name].append((time.perf_counter() - t) * 1e3)
    return {k: float(np.median(v)) for k, v in acc.items()}
