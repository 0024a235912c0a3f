"""FK + projection + residual Jacobian throughput over a batch of random persons."""

from __future__ import annotations

import numpy as np
import warp as wp
from wtrack.kernels import forward_kinematics, make_data, project_keypoints, residual_jacobian

from wtrack import load_skeleton
from wtrack.model import build_model, person_offsets

from .common import device_name, time_fn


def random_batch(persons: int, layout: str, device: str, seed: int = 0):
    """(skeleton, model, data): ``persons`` active persons in random poses within their limits, 3-6 m away."""
    skel = load_skeleton()
    rng = np.random.default_rng(seed)
    model = build_model(skel, layout, device=device)
    data = make_data(model, persons, device=device)
    bones, kps = person_offsets(skel, layout, rng.uniform(1.5, 1.95, persons))
    dof = rng.uniform(np.maximum(skel.dof_lower, -0.4), np.minimum(skel.dof_upper, 0.4), (persons, skel.dof_count))
    dof[:, 0:3] = np.stack(
        [rng.uniform(-1, 1, persons), rng.uniform(-0.3, 0.3, persons), rng.uniform(3, 6, persons)], 1
    )
    inp = data.inputs
    inp.bone_offset.assign(bones.astype(np.float32))
    inp.kp_offset.assign(kps.astype(np.float32))
    inp.root_base.assign(np.tile(np.array([1, 0, 0, 0], np.float32), (persons, 1)))
    inp.camera.assign(np.tile(np.array([1000, 1000, 640, 360], np.float32), (persons, 1)))
    inp.active.fill_(1)
    data.dof.assign(dof.astype(np.float32))
    return skel, model, data


def bench_kernels(device: str, persons: list[int], layout: str = "body25") -> list[dict]:
    """ms for FK + projection + Jacobian per batch, and persons per second."""
    rows = []
    print(f"# kernels: FK + projection + Jacobian, layout {layout}, device {device_name(device)}")
    print(f"{'persons':>8} {'ms/batch':>10} {'persons/s':>14}")
    for n in persons:
        _, model, data = random_batch(n, layout, device)
        jac = wp.zeros((n, 2 * model.keypoint_count, model.dof_count), dtype=float, device=device)

        def step(model=model, data=data, jac=jac):
            forward_kinematics(model, data)
            project_keypoints(model, data)
            residual_jacobian(model, data, jac)

        t = time_fn(step, max(5, min(200, 20000 // n)), device)
        rows.append({"persons": n, "ms": t * 1e3, "persons_per_s": n / t, "device": device_name(device)})
        print(f"{n:>8} {t * 1e3:>10.3f} {n / t:>14,.0f}")
    return rows
