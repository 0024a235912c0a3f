"""Check the CUDA path against the CPU: the same synthetic scene tracked on both devices, and batch on CUDA.

python examples/gpu_check.py
"""

from __future__ import annotations

import numpy as np
import warp as wp

from wtrack import Tracker, TrackerConfig, track_batch
from wtrack.synth import PersonSpec, make_scene


def main() -> None:
    persons = [PersonSpec(1.65, (-2.0, 5.0), (2.0, 5.2)), PersonSpec(1.8, (2.0, 6.0), (-2.0, 5.5), phase=1.0)]
    scene = make_scene(persons, 60, layout="body25", noise_px=1.5, seed=1)
    runs = {}
    for device in ("cpu", "cuda:0"):
        tr = Tracker(scene.camera, TrackerConfig(), layout="body25", device=device)
        runs[device] = [tr.update(d) for d in scene.frames]
    worst = 0.0
    for a, b in zip(runs["cpu"], runs["cuda:0"], strict=True):
        assert [s.id for s in a] == [s.id for s in b]
        for x, y in zip(a, b, strict=True):
            worst = max(worst, float(np.abs(x.joints_cam - y.joints_cam).max()))
    print(f"cpu vs {wp.get_device('cuda:0').name}: same ids, joints within {worst * 1e3:.3f} mm")
    batch = track_batch([scene.frames] * 3, scene.camera, TrackerConfig(), layout="body25", device="cuda:0")
    for seq in batch:
        for a, b in zip(seq, runs["cuda:0"], strict=True):
            assert [s.id for s in a] == [s.id for s in b]
            for x, y in zip(a, b, strict=True):
                assert np.abs(x.joints_cam - y.joints_cam).max() < 1e-4
    print("batch on cuda equals sequential on cuda")


if __name__ == "__main__":
    main()
