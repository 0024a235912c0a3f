"""Sizing (paper §4.1): each person's size (stature) from the ground plane, refined over a track's first frames.

A person's skeleton is the anthropometric table scaled by the size; :mod:`wtrack.model` turns a size into bone
and keypoint offsets. Monocular scale is otherwise ambiguous: without extrinsics the size is the caller's or the
skeleton's default.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .roles import LayoutRoles, group_mean


def size_from_ground(
    camera: Camera,
    px: np.ndarray,
    weight: np.ndarray,
    roles: LayoutRoles,
    prior: float,
    bounds: tuple[float, float],
    heights: np.ndarray | None = None,
) -> np.ndarray:
    """Object size [m] per candidate from the ground plane (needs extrinsics); NaN where it cannot be read.

    The ground keypoints are back-projected onto the horizontal plane at their rest height, the top keypoints'
    ray is met with the vertical line through that foot point, and the top's height is divided by its rest height.
    Two fixed-point passes correct for the ground keypoints' own height above the floor (ankles are 0.039 H up).

    ``heights``: each candidate's keypoint heights above the floor in its current pose, fractions of size, [N, K]
    (see :func:`pose_heights`); the rest pose's when None — which makes a crouching person short.
    """
    N = px.shape[0]
    out = np.full(N, np.nan)
    if not camera.has_extrinsics or len(roles.ground) == 0 or len(roles.top) == 0 or N == 0:
        return out
    g2d, gok = group_mean(px, weight, roles.ground)
    t2d, tok = group_mean(px, weight, roles.top)
    wg, wt = weight[:, roles.ground], weight[:, roles.top]
    rest = np.broadcast_to(roles.rest_height, weight.shape) if heights is None else heights
    g_frac = (wg * rest[:, roles.ground]).sum(1) / np.maximum(wg.sum(1), 1e-12)
    t_frac = (wt * rest[:, roles.top]).sum(1) / np.maximum(wt.sum(1), 1e-12)
    C = camera.center_world
    dg = camera.rays(g2d) @ camera.R  # world directions (rows): Rᵀ·ray
    dt = camera.rays(t2d) @ camera.R
    size = np.full(N, float(prior))
    ok = gok & tok & (t_frac > g_frac + 1e-3)
    for _ in range(3):
        hg = size * g_frac
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (hg - C[2]) / dg[:, 2]
        ok_pass = ok & (s > 0) & np.isfinite(s)
        foot = C + s[:, None] * dg
        w0 = C - foot
        a = np.einsum("nc,nc->n", dt, dt)
        b = dt[:, 2]
        d = np.einsum("nc,nc->n", dt, w0)
        e = w0[:, 2]
        den = a - b * b
        with np.errstate(divide="ignore", invalid="ignore"):
            h = (a * e - b * d) / den
        z_top = hg + h
        with np.errstate(divide="ignore", invalid="ignore"):
            new = z_top / t_frac
        good = ok_pass & np.isfinite(new) & (np.abs(den) > 1e-9)
        size = np.where(good, new, size)
        ok = good
    lo, hi = bounds
    out[ok & (size >= lo) & (size <= hi)] = size[ok & (size >= lo) & (size <= hi)]
    return out


def pose_heights(skeleton, layout: str, roles: LayoutRoles, dof: np.ndarray, root_base: np.ndarray,
                 up: np.ndarray) -> np.ndarray:  # fmt: skip
    """Keypoint heights above the floor [fractions of size], [N, K], of poses ``dof`` [N, D] (root bases [N, 4],
    the camera frame's up ``up`` [3]): the lowest ground keypoint stands on the floor at its rest height.

    The ground-plane size divides a measured height by these: a person who crouches, kneels or sits is measured
    against their pose, not against standing.
    """
    d = np.array(dof, dtype=np.float64)
    d[:, 0:3] = 0.0
    jp, jr = skeleton.forward_kinematics(d, 1.0, root_base)
    h = skeleton.site_positions(jp, jr, np.ones(len(d)), skeleton.layout_sites(layout)) @ up  # [N, K]
    g = roles.ground
    low = np.argmin(h[:, g], axis=1)
    base = h[np.arange(len(d)), g[low]] - roles.rest_height[g[low]]
    return h - base[:, None]
