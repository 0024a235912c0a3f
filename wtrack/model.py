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
    stature_prior: float = 0.0,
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
        stature_prior: weight of (g·s)², the segment scales' relative change of the stature (g: its gradient), folded
            into every component of the learned prior (the scales join its DOFs with that one block; none without a
            learned prior).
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
        means, prec = pose_prior.means[:, order], w_prior * pose_prior.precisions[:, order[:, None], order[None, :]]
        if stature_prior > 0 and scale.any():
            # The scales join the covered DOFs with the one block stature_prior·g·gᵀ (mean 0) in every component: a
            # dense term the kernels' Gauss–Newton step already handles, equal for all components, so that the
            # best component is the pose's alone. Their table prior (dof_prior) stays.
            extra = np.flatnonzero(scale)
            n, m = len(idx), len(extra)
            g = skeleton.stature_gradient
            block = np.zeros((len(means), n + m, n + m))
            block[:, :n, :n] = prec
            block[:, n:, n:] = stature_prior * np.outer(g, g)
            both = np.concatenate([idx, extra])
            order = np.argsort(both)
            idx = both[order]
            means = np.concatenate([means, np.zeros((len(means), m))], axis=1)[:, order]
            prec = block[:, order[:, None], order[None, :]]
        learned = (idx, means, prec, w_prior * pose_prior.constants)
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
                       stature_prior=config_stature_prior(skeleton, c), device=device)  # fmt: skip


def config_stature_prior(skeleton: Skeleton, config) -> float:
    """The stature prior's weight in the model a config builds: ``stature_prior`` where the segment lengths are
    estimated over the frames (``segment_memory``) and a learned prior carries the block (its weight > 0), else 0
    (the fixed scales do not need it; without a learned prior there is no block to fold it into)."""
    c = config
    learned = config_prior(skeleton, c) is not None and c.w_prior > 0
    return float(c.stature_prior) if (learned and c.adapt_segments and c.segment_memory > 0) else 0.0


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


SEGMENT_VIEWS = 8
"""Headings (evenly spaced) from which :func:`segment_information` sees the rest pose."""


def segment_information(model: Model, skeleton: Skeleton, layout: str, params, sigma_fraction: float,
                        device: wp.context.Devicelike = None, stature_prior: float = 0.0) -> np.ndarray:  # fmt: skip
    """The information one frame's keypoints carry about each segment scale, [D] (1/scale²; 0 for the other DOFs).

    It is the Fisher information of the fit term at a perfect fit — the Gauss–Newton matrix of the solve
    (:func:`wtrack.kernels.linearize`) — marginalised over every other DOF (a Schur complement, so a segment whose
    length trades against a turn of the body in depth counts for little), with the pose priors in and the segment
    scales' own table prior out, averaged over the rest pose seen from ``SEGMENT_VIEWS`` headings at 4 m with
    σ = ``sigma_fraction`` × the person's projected extent (as the tracker sets it; the result does not depend on
    the distance or the focal length). For human26 seen through BODY_25 it is about 8 for the torso and the upper
    arm, 0.7 for the shoulder width (their width only: it trades against a turn of the chest) and 0.3 for the hip width
    per frame: what the tracker needs to weigh a person's
    frames as evidence for their segment lengths (``TrackerConfig.segment_memory``).
    """
    from .kernels import forward_kinematics, linearize, make_data, make_scratch, project_keypoints

    scale = skeleton.dof_kind == DofKind.SCALE
    out = np.zeros(skeleton.dof_count)
    if not scale.any():
        return out
    V, D = SEGMENT_VIEWS, skeleton.dof_count
    data = make_data(model, V, device)
    inp = data.inputs
    bones, kps = person_offsets(skeleton, layout, skeleton.size_default)
    inp.bone_offset.assign(np.tile(bones, (V, 1, 1)).astype(np.float32))
    inp.kp_offset.assign(np.tile(kps, (V, 1, 1)).astype(np.float32))
    # Body up (+y) to camera up (−y), facing the camera (body forward +z to camera −z): half a turn about x.
    inp.root_base.assign(np.tile(np.array([1.0, 0.0, 0.0, 0.0], np.float32), (V, 1)))
    inp.camera.assign(np.tile(np.array([1000.0, 1000.0, 640.0, 360.0], np.float32), (V, 1)))
    inp.active.fill_(1)
    dof = np.zeros((V, D), np.float32)
    dof[:, 2] = 4.0  # metres ahead of the camera
    heading = np.flatnonzero((skeleton.dof_joint == 0) & (skeleton.dof_kind == DofKind.ROTATION))[0]
    dof[:, heading] = np.arange(V) * (2.0 * np.pi / V)
    data.dof.assign(dof)
    forward_kinematics(model, data)
    project_keypoints(model, data)
    px = data.kp_px.numpy()
    inp.obs_px.assign(px)
    inp.obs_w.fill_(1.0)
    sigma = (sigma_fraction * np.max(px.max(1) - px.min(1), axis=1)).astype(np.float32)
    inp.sigma.assign(sigma)
    inp.sigma_start.assign(sigma)
    inp.dof_pred.assign(dof)
    scratch = make_scratch(model, V, device, "thread")
    linearize(model, data, params, scratch)
    H = scratch.arrays.hess.numpy()[:, :D, :D].astype(np.float64)
    H = np.tril(H) + np.swapaxes(np.tril(H, -1), 1, 2)  # the thread solver fills the lower triangle
    s, o = np.flatnonzero(scale), np.flatnonzero(~scale)
    # The scales' own priors' curvature is not the data's.
    own = np.diag(model.arrays.dof_prior.numpy()[s])
    if stature_prior > 0:
        own = own + stature_prior * np.outer(skeleton.stature_gradient, skeleton.stature_gradient)
    info = []
    for h in H:
        hss = h[np.ix_(s, s)] - own
        hos = h[np.ix_(o, s)]
        hoo = h[np.ix_(o, o)] + 1e-9 * np.eye(len(o))
        info.append(np.diag(hss - hos.T @ np.linalg.solve(hoo, hos)))
    out[s] = np.maximum(np.mean(info, axis=0), 1e-3)
    return out
