"""Soak: RSS and ms per frame over a long run with recording on, then the JSON export's peak memory — the recording
spooled to disk (what ``wtrack track`` does) and held in memory, each in its own process (clean peak figures).

python -m benchmarks soak [--frames 30000] [--persons 4] [--mode both|spool|memory]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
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


def bench_soak(frames: int, persons: int, device: str = "cpu", mode: str = "both") -> list[dict]:
    """Both modes in child processes (``mode="both"``), or one mode here, printing a row per checkpoint."""
    if mode == "both":
        rows = []
        for m in ("spool", "memory"):
            cmd = [sys.executable, "-m", "benchmarks", "soak", "--frames", str(frames), "--persons", str(persons),
                   "--device", device, "--mode", m]  # fmt: skip
            out = subprocess.run(cmd, capture_output=True, text=True)
            print(out.stdout, end="")
            if out.returncode != 0:
                print(out.stderr[-2000:], file=sys.stderr)
                raise SystemExit(out.returncode)
            rows.append(json.loads(out.stdout.strip().splitlines()[-1].removeprefix("ROWS ")))
        spool, memory = rows
        print(
            f"peak RSS, recording and JSON export included, {spool['rows'][0]['frames']} -> {frames} frames: "
            f"spooled {spool['peak_growth_pct']:+.1f}%, in memory {memory['peak_growth_pct']:+.1f}%"
        )
        return rows
    return [_soak(frames, persons, device, mode == "spool")]


def _soak(frames: int, persons: int, device: str, spooled: bool) -> dict:
    scene = crowd_scene(persons, 300, seed=1)
    tr = Tracker(scene.camera, TrackerConfig(), layout="body25", device=device)
    marks = sorted({m for m in (1000, 3000, 10000, 30000, frames) if m <= frames})
    rows, t0, done = [], time.perf_counter(), 0
    label = "spooled to disk" if spooled else "in memory"
    print(f"# soak: {persons} persons, {frames} frames, recording {label}, {device_name(device)}")
    print(f"{'frames':>8} {'RSS MB':>8} {'ms/frame':>9}")
    with tempfile.TemporaryDirectory() as d:
        rec = Recording.for_tracker(tr, 30.0, spool=d if spooled else None)
        for f in range(frames):
            det = scene.frames[f % len(scene.frames)]
            det.index = f
            rec.add(f, tr.update(det))
            if f + 1 in marks:
                ms = (time.perf_counter() - t0) / (f + 1 - done) * 1e3
                rows.append({"frames": f + 1, "rss_mb": _rss_mb(), "ms_per_frame": ms})
                print(f"{f + 1:>8} {rows[-1]['rss_mb']:>8.0f} {ms:>9.2f}")
                if len(rows) == 1:  # the first checkpoint's export: the peak a short run reaches
                    to_json(rec, Path(d) / "first.json")
                    peak_first = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
                    print(f"  export at {f + 1} frames: peak RSS {peak_first:.0f} MB")
                t0, done = time.perf_counter(), f + 1
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        t = time.perf_counter()
        to_json(rec, Path(d) / "soak.json")
        seconds = time.perf_counter() - t
        size = (Path(d) / "soak.json").stat().st_size / 2**20
        rec.close()
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    first, last = rows[0]["rss_mb"], rows[-1]["rss_mb"]
    growth = (last - first) / first * 100
    peak_growth = (peak - peak_first) / peak_first * 100
    print(f"export: JSON {size:.0f} MB in {seconds:.1f} s; peak RSS {peak:.0f} MB (before the export {before:.0f})")
    print(
        f"RSS while tracking {first:.0f} -> {last:.0f} MB ({growth:+.1f}%); peak with the export {peak_first:.0f} MB "
        f"at {rows[0]['frames']} frames -> {peak:.0f} MB at {rows[-1]['frames']} ({peak_growth:+.1f}%)"
    )
    result = {"mode": "spool" if spooled else "memory", "rows": rows, "json_mb": size, "export_s": seconds,
              "peak_first_mb": peak_first, "peak_mb": peak, "growth_pct": growth,
              "peak_growth_pct": peak_growth}  # fmt: skip
    print("ROWS " + json.dumps(result))
    return result
