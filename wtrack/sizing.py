"""Sizing (paper §4.1): each person's size (stature) from the ground plane, refined over a track's first frames and
then over the frames in which its fit stands upright (:meth:`wtrack.Tracker` ``_refine_sizes``).

A person's skeleton is the anthropometric table scaled by the size; :mod:`wtrack.model` turns a size into bone
and keypoint offsets. Monocular scale is otherwise ambiguous: without extrinsics the size is the caller's or the
skeleton's default.
"""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .roles import LayoutRoles, group_mean


def size_from_ground(
    camera: Camera, px: np.ndarray, weight: np.ndarray, roles: LayoutRoles, prior: float, bounds: tuple[float, float]
) -> np.ndarray:
    """Object size [m] per candidate from the ground plane (needs extrinsics); NaN where it cannot be read.

    The ground keypoints are back-projected onto the horizontal plane at their rest height, the top keypoints'
    ray is met with the vertical line through that foot point, and the top's height is divided by its rest height.
    The top is the skeleton's ``top`` group, or where none of it is visible the highest visible ``upright`` group
    (a person seen from behind shows no face: ears or shoulders then).
    Two fixed-point passes correct for the ground keypoints' own height above the floor (ankles are 0.039 H up).
    """
    N = px.shape[0]
    out = np.full(N, np.nan)
    if not camera.has_extrinsics or len(roles.ground) == 0 or len(roles.top) == 0 or N == 0:
        return out
    g2d, gok = group_mean(px, weight, roles.ground)
    wg = weight[:, roles.ground]
    g_frac = (wg * roles.rest_height[roles.ground]).sum(1) / np.maximum(wg.sum(1), 1e-12)
    t2d, tok, t_frac = np.zeros((N, 2)), np.zeros(N, dtype=bool), np.zeros(N)
    # The top group (the face) first; where none of it is seen (a person walking away: detectors give the face
    # no confidence from behind), the highest upright group that is (the ears, then the shoulders).
    tall = 0.7 * roles.rest_height.max()  # a fallback top stands high on the body (not the hips)
    fallback = [g for g in reversed(roles.upright[1:]) if roles.rest_height[g].mean() >= tall]
    for group in [roles.top, *fallback]:
        m2d, mok = group_mean(px, weight, group)
        fill = mok & ~tok
        if not fill.any():
            continue
        wt = weight[fill][:, group]
        t2d[fill] = m2d[fill]
        t_frac[fill] = (wt * roles.rest_height[group]).sum(1) / np.maximum(wt.sum(1), 1e-12)
        tok |= fill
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
