"""Tracker.update() on synthetic crowds: ms per frame for several person counts, and where the time goes."""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from wtrack import Tracker, TrackerConfig
from wtrack.synth import crowd_scene

from .common import device_name


def bench_tracker(
    device: str, persons: list[int], frames: int = 150, config: TrackerConfig | None = None
) -> list[dict]:
    """Print and return median ms per update() (after the first 10 frames) per person count."""
    cfg = config or TrackerConfig()
    print(f"# tracker: ms per update(), solver {cfg.solver.value}, {cfg.iterations} iterations, layout body25, "
          f"device {device_name(device)}")  # fmt: skip
    print(f"{'persons':>8} {'frames':>7} {'median ms':>10} {'p90 ms':>8} {'tracked':>8}")
    rows = []
    for n in persons:
        scene = crowd_scene(n, frames, seed=n)
        tr = Tracker(scene.camera, cfg, layout="body25", device=device)
        times, tracked = [], []
        for det in scene.frames:
            t = time.perf_counter()
            states = tr.update(det)
            wp.synchronize_device(device)
            times.append(time.perf_counter() - t)
            tracked.append(sum(s.detection >= 0 for s in states))
        t_ms = np.array(times[10:]) * 1e3
        row = {
            "persons": n,
            "frames": frames,
            "median_ms": float(np.median(t_ms)),
            "p90_ms": float(np.percentile(t_ms, 90)),
            "tracked": float(np.mean(tracked[10:])),
            "iterations": cfg.iterations,
            "device": device_name(device),
        }
        rows.append(row)
        print(f"{n:>8} {frames:>7} {row['median_ms']:>10.2f} {row['p90_ms']:>8.2f} {row['tracked']:>8.1f}")
        if n == max(persons):
            phases = phase_profile(tr, scene.frames[-20:], device)
            text = ", ".join(f"{k} {v:.2f}" for k, v in phases.items())
            print(f"         where the time goes at {n} persons (median ms): {text}")
    return rows


def phase_profile(tr: Tracker, frames, device: str) -> dict:
    """Median ms of the tracker's three host phases and its two launches, synchronising after each."""
    acc: dict[str, list[float]] = {}

    def timed(name, fn, *args):
        t = time.perf_counter()
        out = fn(*args)
        wp.synchronize_device(device)
        acc.setdefault(name, []).append((time.perf_counter() - t) * 1e3)
        return out

    for det in frames:
        frame = timed("begin (host, uploads)", tr.begin, det)
        if frame.needs_prediction:
            timed("predict launch", tr.launcher.predict)
        if timed("plan (association, uploads)", tr.plan, frame):
            timed("solve launch", tr.launcher.solve)
        timed("finish (readback, states)", tr.finish, frame)
    return {k: float(np.median(v)) for k, v in acc.items()}
