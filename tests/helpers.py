"""Test helpers: a small batch of random persons on the kernels."""

from __future__ import annotations

import numpy as np
import warp as wp
from wtrack.kernels import make_data

from wtrack import load_skeleton
from wtrack.model import build_model, person_offsets
from wtrack.prior import load_prior

CAMERA = np.array([1000.0, 1010.0, 640.0, 360.0], dtype=np.float32)  # fx, fy, cx, cy [px]
FACING_CAMERA = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)  # x, y, z, w: body up (+y) to camera −y


def random_pose(skel, rng: np.random.Generator, depth: float = 3.0, spread: float = 0.5) -> np.ndarray:
    """A pose inside the joint limits (angles within ±spread rad), root about ``depth`` m in front of the camera."""
    lo = np.maximum(skel.dof_lower, -spread)
    hi = np.minimum(skel.dof_upper, spread)
    dof = rng.uniform(lo, hi)
    dof[0:3] = [rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3), depth + rng.uniform(-0.5, 0.5)]
    return dof


def batch(persons: int, layout: str = "body25", seed: int = 0, device: str = "cpu", w_pose: float = 0.0,
          w_prior: float = 0.0, stature_prior: float = 0.0):  # fmt: skip
    """(skeleton, model, data, heights) with ``persons`` active random persons; ``w_prior`` > 0 adds the skeleton's
    learned pose prior at that weight, ``stature_prior`` > 0 its block over the segment scales."""
    skel = load_skeleton()
    rng = np.random.default_rng(seed)
    prior = load_prior(skel.pose_prior) if w_prior > 0 else None
    model = build_model(skel, layout, w_pose=w_pose, pose_prior=prior, w_prior=w_prior, device=device,
                        stature_prior=stature_prior)  # fmt: skip
    data = make_data(model, persons, device=device)
    heights = rng.uniform(1.5, 1.95, persons)
    bones, kps = person_offsets(skel, layout, heights)
    dofs = np.stack([random_pose(skel, rng) for _ in range(persons)])
    inp = data.inputs
    inp.bone_offset.assign(bones.astype(np.float32))
    inp.kp_offset.assign(kps.astype(np.float32))
    inp.root_base.assign(np.tile(FACING_CAMERA, (persons, 1)))
    inp.camera.assign(np.tile(CAMERA, (persons, 1)))
    inp.active.assign(np.ones(persons, dtype=np.int32))
    data.dof.assign(dofs.astype(np.float32))
    return skel, model, data, heights


def set_observations(data, obs: np.ndarray, conf: np.ndarray, sigma: float = 30.0) -> None:
    inp = data.inputs
    inp.obs_px.assign(obs.astype(np.float32))
    inp.obs_w.assign(conf.astype(np.float32))
    inp.sigma.fill_(sigma)
    inp.sigma_start.fill_(sigma)
    wp.synchronize()
