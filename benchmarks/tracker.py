"""Tracker.update() on synthetic crowds: ms per frame for several person counts, and where the time goes."""

from __future__ import annotations

import time

import numpy as np
import warp as wp

from wtrack import Tracker, TrackerConfig
from wtrack.synth import crowd_scene

from .common import device_name


def timed_updates(tr: Tracker, frames, device: str) -> tuple[list[float], list]:
    """(seconds per update(), each frame's states) over ``frames``, synchronised with the device."""
    times, states = [], []
    for det in frames:
        t = time.perf_counter()
        states.append(tr.update(det))
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    return times, states


def bench_tracker(
    device: str, persons: list[int], frames: int = 150, config: TrackerConfig | None = None
) -> list[dict]:
    """Print and return median ms per update() (after the first 10 frames) per person count; where the config
    filters its output, the same scene without the filter too, and where it caps settled tracks' iterations, the
    same scene with every track at the full count. The trackers take each frame in turn, so that a machine whose
    speed drifts (a shared VM) slows them alike."""
    cfg = config or TrackerConfig()
    print(f"# tracker: ms per update(), solver {cfg.solver.value}, {cfg.iterations} iterations "
          f"({cfg.settled_iterations or cfg.iterations} for settled tracks), layout body25, "
          f"device {device_name(device)}")  # fmt: skip
    print(f"{'persons':>8} {'frames':>7} {'median ms':>10} {'p90 ms':>8} {'tracked':>8} {'unfiltered ms':>14} "
          f"{'all-full ms':>12}")  # fmt: skip
    rows = []
    for n in persons:
        scene = crowd_scene(n, frames, seed=n)
        configs = {"default": cfg}
        if cfg.output_filter:
            configs["unfiltered"] = cfg.replace(output_filter=False)
        if 0 < cfg.settled_iterations < cfg.iterations:
            configs["all_full"] = cfg.replace(settled_iterations=0)
        trackers = {k: Tracker(scene.camera, c, layout="body25", device=device) for k, c in configs.items()}
        times = {k: [] for k in configs}
        all_states = []
        for det in scene.frames:
            for k, tr in trackers.items():
                t, st = timed_updates(tr, [det], device)
                times[k] += t
                if k == "default":
                    all_states += st
        ms = {k: np.array(v[10:]) * 1e3 for k, v in times.items()}
        tr = trackers["default"]
        tracked = [sum(s.detection >= 0 for s in states) for states in all_states]
        t_ms = ms["default"]
        unfiltered = float(np.median(ms["unfiltered"])) if "unfiltered" in ms else float("nan")
        full = float(np.median(ms["all_full"])) if "all_full" in ms else float("nan")
        row = {
            "persons": n,
            "frames": frames,
            "median_ms": float(np.median(t_ms)),
            "p90_ms": float(np.percentile(t_ms, 90)),
            "tracked": float(np.mean(tracked[10:])),
            "iterations": cfg.iterations,
            "device": device_name(device),
            "unfiltered_ms": unfiltered,
            "settled_iterations": cfg.settled_iterations,
            "all_full_ms": full,
        }
        rows.append(row)
        print(f"{n:>8} {frames:>7} {row['median_ms']:>10.2f} {row['p90_ms']:>8.2f} {row['tracked']:>8.1f} "
              f"{unfiltered:>14.2f} {full:>12.2f}")  # fmt: skip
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


def bench_offline(device: str, persons: list[int], frames: int = 150) -> list[dict]:
    """Online update() against offline refinement of the same frames, ms per frame, and the learned prior's cost:
    the online tracker with the rest-pose pull instead (same scenes, same process, interleaved)."""
    from wtrack.offline import ObservationLog, refine

    print(f"# online vs offline, ms per frame (median online; offline = refine() total / frames), body25, "
          f"device {device_name(device)}")  # fmt: skip
    print(f"{'persons':>8} {'online':>8} {'no prior':>9} {'prior x':>8} {'offline':>8} {'offline/online':>15}")
    rows = []
    for n in persons:
        scene = crowd_scene(n, frames, seed=n)
        med = {}
        for label, cfg in (("none", TrackerConfig(pose_prior="none")), ("prior", TrackerConfig())):
            tr = Tracker(scene.camera, cfg, layout="body25", device=device)
            tr.observation_log = ObservationLog() if label == "prior" else None
            times, states = timed_updates(tr, scene.frames, device)
            med[label] = float(np.median(np.array(times[10:]) * 1e3))
        refine(tr, states[-20:], tr.observation_log)  # compile and warm up (the latest 20 updates)
        t = time.perf_counter()
        refine(tr, states, tr.observation_log)
        wp.synchronize_device(device)
        off = (time.perf_counter() - t) * 1e3 / frames
        row = {"persons": n, "online_ms": med["prior"], "online_no_prior_ms": med["none"], "offline_ms": off,
               "device": device_name(device)}  # fmt: skip
        rows.append(row)
        print(f"{n:>8} {med['prior']:>8.2f} {med['none']:>9.2f} {med['prior'] / med['none']:>8.2f} {off:>8.2f} "
              f"{off / med['prior']:>15.2f}")  # fmt: skip
    return rows
