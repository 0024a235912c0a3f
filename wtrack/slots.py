"""The bridge between a Skeleton and the kernels: kernel Model construction and per-person slot arrays."""

from __future__ import annotations

import numpy as np
import warp as wp

from .kernels import Data, Model, make_data, make_model
from .skeleton import DOF_TRANSLATION, Skeleton


def build_model(
    skeleton: Skeleton, layout: str, *, smooth_translation_scale: float = 0.1, device: wp.context.Devicelike = None
) -> Model:
    """The kernel Model of ``skeleton`` observed through keypoint ``layout``.

    Args:
        smooth_translation_scale: metres of root motion that cost as much smoothness as one radian [m].
    """
    sites = skeleton.layout_sites(layout)
    smooth = np.where(skeleton.dof_kind == DOF_TRANSLATION, 1.0 / smooth_translation_scale**2, 1.0)
    return make_model(
        skeleton.joint_parent,
        skeleton.joint_dof_start,
        skeleton.joint_dof_count,
        skeleton.dof_kind,
        skeleton.dof_axis,
        skeleton.dof_lower,
        skeleton.dof_upper,
        smooth,
        skeleton.site_joint[sites],
        dof_prior=(skeleton.dof_joint > 0).astype(np.float64),
        device=device,
    )


def person_offsets(skeleton: Skeleton, layout: str, size: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Personalised bone offsets [m] ([..., J, 3]) and keypoint offsets [m] ([..., K, 3]) for object size(s) [m]."""
    sites = skeleton.layout_sites(layout)
    return skeleton.bone_offsets(size), skeleton.site_offsets(size)[..., sites, :]


def allocate(model: Model, capacity: int, device: wp.context.Devicelike = None, requires_grad: bool = False) -> Data:
    """Data for ``capacity`` person slots, all inactive."""
    return make_data(model, capacity, device=device, requires_grad=requires_grad)
