"""Self-calibration alone on wtrack eval's scenes: camera height, pitch (and focal length) against the truth.

Faster than ``wtrack eval --camera intrinsics`` (no tracking, except ``--online``, where the tracker's own ids feed
the estimate), so every scene can be drawn at several noise levels and noise seeds; and the ms per estimate.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from wtrack.calibration import calibrate
from wtrack.config import TrackerConfig
from wtrack.eval.runner import SCENES, scene_camera_as_given, seed_of
from wtrack.eval.scenes import NoiseModel, render
from wtrack.roles import LayoutRoles
from wtrack.skeleton import load_skeleton
from wtrack.tracker import Tracker


def bench_calibration(shared: Path, noises: list[str], seeds: int, camera_info: str, online: bool) -> None:
    """Print per scene the camera height error [%] and pitch error [deg] of each run, then the shares within 5% /
    2° (and the focal length within 5% where it is estimated) and the mean ms per whole-input estimate."""
    if not (shared / "data" / "mocap").is_dir():
        raise SystemExit(f"benchmarks calibration: {shared / 'data' / 'mocap'} not found (pass --shared PATH)")
    skel = load_skeleton()
    H, P, F, ms = [], [], [], []
    print(f"self-calibration, camera told: {camera_info}, {'online (tracker ids)' if online else 'whole input'}, "
          f"noise {','.join(noises)}, {seeds} draw(s) each; CPU")  # fmt: skip
    for name, spec in SCENES.items():
        placements, cam = spec.build(shared, spec.frames)
        rows = []
        for noise in noises:
            for k in range(seeds):  # the draws wtrack eval --seeds makes
                sc = render(name, placements, spec.frames, cam, NoiseModel.named(noise), seed=seed_of(name, noise, k))
                camera, focal = scene_camera_as_given(sc.camera, camera_info)
                stature = float(np.mean(list(sc.sizes.values())))
                t = time.perf_counter()
                if online:
                    tr = Tracker(camera, TrackerConfig(population_height=stature), layout=sc.layout)
                    for det in sc.frames:
                        tr.update(det)
                    est = tr.floor
                else:
                    est = calibrate(sc.frames, camera, LayoutRoles.build(skel, sc.layout), stature,
                                    estimate_focal=focal, with_uncertainty=False)  # fmt: skip
                    ms.append((time.perf_counter() - t) * 1e3)
                up = sc.camera.R[:, 2]
                true_h = float(-(sc.camera.R.T @ sc.camera.t)[2])
                true_p = float(np.degrees(np.arcsin(np.clip(-up[2], -1, 1))))
                if est is None:
                    rows.append((np.nan, np.nan, np.nan))
                else:
                    rows.append((100 * (est.camera_height / true_h - 1), est.pitch_deg - true_p,
                                 100 * (est.focal / sc.camera.fx - 1)))  # fmt: skip
        r = np.array(rows)
        H += list(r[:, 0])
        P += list(r[:, 1])
        F += list(r[:, 2])
        print(f"  {name:10s} height % " + " ".join(f"{x:+5.0f}" for x in r[:, 0]) + "   pitch ° "
              + " ".join(f"{x:+5.1f}" for x in r[:, 1]))  # fmt: skip
    H, P, F = (np.array(a) for a in (H, P, F))
    line = (f"{len(H)} runs: camera height within 5% {np.mean(np.abs(H) < 5) * 100:.0f}% (median error "
            f"{np.nanmedian(np.abs(H)):.1f}%), pitch within 2° {np.mean(np.abs(P) < 2) * 100:.0f}% (mean |error| "
            f"{np.nanmean(np.abs(P)):.1f}°)")  # fmt: skip
    if camera_info.startswith("size"):
        line += f", focal length within 5% {np.mean(np.abs(F) < 5) * 100:.0f}%"
    if ms:
        line += f"; {np.mean(ms):.0f} ms per whole-input estimate"
    print(line)
