"""The body model on the kernels' side: a Skeleton seen through a keypoint layout as a kernel Model, the per-DOF
weights of the energy's terms, and the personalised bone and keypoint offsets of a person of a given size."""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import warp as wp

from .kernels import DofKind, Model, make_model
from .prior import PosePrior, load_prior
from .skeleton import Skeleton


def build_model(
    skeleton: Skeleton,
    layout: str,
    *,
    smooth_translation_scale: float = 0.1,
    smooth_scale_step: float = 0.01,
    w_pose: float = 0.0,
    scale_prior_sd: float = 0.08,
    adapt_segments: bool = True,
    pose_prior: PosePrior | None = None,
    w_prior: float = 1.0,
    device: wp.context.Devicelike = None,
) -> Model:
    """The kernel Model of ``skeleton`` observed through keypoint ``layout``.

    Args:
        smooth_translation_scale: metres of root motion that cost as much smoothness as one radian [m].
        smooth_scale_step: change of a segment scale per frame that costs as much smoothness as one radian.
        w_pose: weight of the pull of every joint angle (and the root's tilt) toward the rest pose.
        scale_prior_sd: how far segment scales may stray from the anthropometric table (a Gaussian prior's sd).
        adapt_segments: False fixes every segment scale at the table value.
        pose_prior: a learned prior (:mod:`wtrack.prior`); it replaces the pull toward the rest pose on the DOFs it
            covers (the others keep ``w_pose``).
        w_prior: weight of the learned prior's energy (folded into its precisions and constants).
    The pose-prior weights are folded into ``dof_prior`` (run the solver with ``SolveParams.w_pose = 1``).
    """
    sites = skeleton.layout_sites(layout)
    smooth = smooth_weights(skeleton, smooth_translation_scale, smooth_scale_step)
    scale = skeleton.dof_kind == DofKind.SCALE
    prior = w_pose * pose_prior_weights(skeleton) + np.where(scale, 1.0 / scale_prior_sd**2, 0.0)
    learned = None
    if pose_prior is not None and w_prior > 0:
        idx = pose_prior.dof_indices(skeleton.dof_names)
        order = np.argsort(idx)  # the kernels walk the covered DOFs in ascending order
        idx = idx[order]
        prior[idx] = 0.0
        learned = (idx, pose_prior.means[:, order], w_prior * pose_prior.precisions[:, order[:, None], order[None, :]],
                   w_prior * pose_prior.constants)  # fmt: skip
    lower = np.where(scale & (not adapt_segments), 0.0, skeleton.dof_lower)
    upper = np.where(scale & (not adapt_segments), 0.0, skeleton.dof_upper)
    return make_model(
        skeleton.joint_parent,
        skeleton.joint_dof_start,
        skeleton.joint_dof_count,
        skeleton.dof_kind,
        skeleton.dof_axis,
        lower,
        upper,
        smooth,
        skeleton.site_joint[sites],
        dof_prior=prior,
        joint_scale_dof=skeleton.joint_scale_dof,
        kp_contact=contact_keypoints(skeleton, layout),
        pose_prior=learned,
        device=device,
    )


def contact_keypoints(skeleton: Skeleton, layout: str) -> np.ndarray:
    """Which keypoints of ``layout`` touch the floor when standing (the skeleton's ``init.ground`` role), [K]."""
    ground = set(skeleton.init.get("ground", []))
    return np.array([name in ground for name in skeleton.layouts[layout]], dtype=bool)


def model_for_config(skeleton: Skeleton, layout: str, config, device: wp.context.Devicelike = None) -> Model:
    """:func:`build_model` with the weights of a resolved :class:`wtrack.TrackerConfig`."""
    c = config
    return build_model(skeleton, layout, smooth_translation_scale=c.smooth_translation_scale,
                       smooth_scale_step=c.smooth_scale_step, w_pose=c.w_pose, scale_prior_sd=c.scale_prior_sd,
                       adapt_segments=c.adapt_segments, pose_prior=config_prior(skeleton, c), w_prior=c.w_prior,
                       device=device)  # fmt: skip


def config_prior(skeleton: Skeleton, config) -> PosePrior | None:
    """The learned prior a config asks for: its ``pose_prior`` file, else the skeleton's; None for ``"none"``."""
    name = config.pose_prior if config.pose_prior is not None else skeleton.pose_prior
    if not name or name == "none":
        return None
    return _cached_prior(str(name))


@lru_cache(maxsize=8)
def _cached_prior(path: str) -> PosePrior:
    return load_prior(path)


def smooth_weights(skeleton: Skeleton, translation_scale: float = 0.1, scale_step: float = 0.01) -> np.ndarray:
    """Per-DOF weights s_d of the smoothness term E_A [1/rad², 1/m², 1/scale²]."""
    kind = skeleton.dof_kind
    return np.where(
        kind == DofKind.TRANSLATION,
        1.0 / translation_scale**2,
        np.where(kind == DofKind.SCALE, 1.0 / scale_step**2, 1.0),
    )


def pose_prior_weights(skeleton: Skeleton) -> np.ndarray:
    """Per-DOF weights of the pose prior E_P: every joint angle, and the root's tilt (rotations about axes other
    than the body's up axis: objects stand upright), but neither the root's heading nor its position."""
    w = ((skeleton.dof_joint > 0) & (skeleton.dof_kind == DofKind.ROTATION)).astype(np.float64)
    up = np.array([0.0, 1.0, 0.0])
    root_rot = (skeleton.dof_joint == 0) & (skeleton.dof_kind == DofKind.ROTATION)
    w[root_rot & (np.abs(skeleton.dof_axis @ up) < 0.5)] = 1.0
    return w


def person_offsets(skeleton: Skeleton, layout: str, size: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Personalised bone offsets [m] ([..., J, 3]) and keypoint offsets [m] ([..., K, 3]) for object size(s) [m]."""
    sites = skeleton.layout_sites(layout)
    return skeleton.bone_offsets(size), skeleton.site_offsets(size)[..., sites, :]
