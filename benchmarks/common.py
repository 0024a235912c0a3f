"""Shared pieces of the benchmarks: device names and timing."""

from __future__ import annotations

import os
import platform
import time

import numpy as np
import warp as wp


def device_name(device: str) -> str:
    """The device as printed with every figure: ``cpu (x86_64, 2 cores)`` or ``cuda:0 (NVIDIA H100 80GB HBM3)``."""
    d = wp.get_device(device)
    if d.is_cpu:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        return f"cpu ({platform.processor() or platform.machine()}, {cores} cores)"
    return f"{d.alias} ({d.name})"


def time_fn(fn, repeat: int, device: str) -> float:
    """Median seconds per call of fn over ``repeat`` calls (after one warm-up), synchronising ``device``."""
    fn()
    wp.synchronize_device(device)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        wp.synchronize_device(device)
        times.append(time.perf_counter() - t)
    return float(np.median(times))
