"""Soak: RSS and ms per frame over a long run with recording on, then the export's peak memory.

python -m benchmarks soak [--frames 30000] [--persons 8]
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

from wtrack import Tracker, TrackerConfig
from wtrack.export import to_json
from wtrack.record import Recording
from wtrack.synth import crowd_scene

from .common import device_name


def _rss_mb() -> float:
    """Resident set size now [MB] (Linux /proc)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize() / 2**20


def bench_soak(frames: int, persons: int, device: str = "cpu") -> list[dict]:
    """Track a looping ``persons``-person crowd for ``frames`` frames with a Recording, printing RSS and ms/frame at
    checkpoints, then write the JSON and print the peak RSS."""
    scene = crowd_scene(persons, 300, seed=1)
    tr = Tracker(scene.camera, TrackerConfig(), layout="body25", device=device)
    rec = Recording.for_tracker(tr, 30.0)
    marks = sorted({m for m in (1000, 3000, 10000, 30000, frames) if m <= frames})
    rows, t0, done = [], time.perf_counter(), 0
    print(f"# soak: {persons} persons, {frames} frames, recording on, {device_name(device)}")
    print(f"{'frames':>8} {'RSS MB':>8} {'ms/frame':>9}")
    for f in range(frames):
        det = scene.frames[f % len(scene.frames)]
        det.index = f
        rec.add(f, tr.update(det))
        if f + 1 in marks:
            ms = (time.perf_counter() - t0) / (f + 1 - done) * 1e3
            rows.append({"frames": f + 1, "rss_mb": _rss_mb(), "ms_per_frame": ms})
            print(f"{f + 1:>8} {rows[-1]['rss_mb']:>8.0f} {ms:>9.2f}")
            t0, done = time.perf_counter(), f + 1
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        to_json(rec, Path(d) / "soak.json")
        size = (Path(d) / "soak.json").stat().st_size / 2**20
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"export: JSON {size:.0f} MB in {time.perf_counter() - t:.1f} s; peak RSS {peak:.0f} MB")
    growth = (rows[-1]["rss_mb"] - rows[0]["rss_mb"]) / max(rows[-1]["frames"] - rows[0]["frames"], 1)
    print(f"RSS growth {growth * 1e3:.1f} MB per 1000 frames ({growth * 1e6 / persons:.0f} bytes per person-frame)")
    return rows
