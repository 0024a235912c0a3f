"""Seconds to write USD (.usdc and .usda), glTF (GLB), BVH and JSON for many long tracks."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from wtrack import load_skeleton
from wtrack.export import to_bvh, to_gltf, to_json, to_usd
from wtrack.record import Recording, Track
from wtrack.synth import default_camera

from .common import device_name


def bench_export(persons: int, frames: int, out_dir: str | None = None) -> dict:
    """Seconds to write USD (.usdc and .usda), BVH and JSON for ``persons`` tracks of ``frames`` frames."""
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
            ("glb", lambda: to_gltf(rec, d / "bench.glb")),
            ("bvh", lambda: to_bvh(rec, d / "bvh")),
            ("json", lambda: to_json(rec, d / "bench.json")),
        ):
            t = time.perf_counter()
            fn()
            rows[name] = time.perf_counter() - t
    print(f"# export: {persons} persons x {frames} frames, {device_name('cpu')}")
    for k, v in rows.items():
        print(f"{k:>6} {v:8.2f} s")
    return rows
