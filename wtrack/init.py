"""Initialisation of new tracks (paper §4.1–4.2): size from the ground plane, root by Eq. 2–3, initial facing.

Everything is vectorised over the N new candidates of a frame. Which keypoints play which role (root, torso ends,
left/right pairs, ground contact, top) is data from the skeleton file's ``init`` section, so nothing here is
human-specific.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .camera import Camera
from .skeleton import Skeleton


@dataclass
class LayoutRoles:
    """Layout indices (into the K keypoints) of the initialisation roles, with their rest geometry.

    Attributes:
        root, upper, lower, ground, top: keypoint indices of each group (may be empty).
        lr_pairs: [n, 2] (left, right) keypoint index pairs.
        rest_height: rest height of every keypoint above the skeleton's lowest point, fractions of size, [K].
        rest_kp: rest keypoint positions in the body frame, root at the origin, fractions of size, [K, 3].
        depth_length: rest distance between the upper and lower group centres, fractions of size.
    """

    root: np.ndarray
    upper: np.ndarray
    lower: np.ndarray
    ground: np.ndarray
    top: np.ndarray
    lr_pairs: np.ndarray
    rest_height: np.ndarray
    rest_kp: np.ndarray
    depth_length: float

    @classmethod
    def build(cls, skel: Skeleton, layout: str) -> LayoutRoles:
        names = skel.layouts[layout]
        where = {n: i for i, n in enumerate(names)}
        init = skel.init

        def idx(group) -> np.ndarray:
            return np.array([where[s] for s in group if s in where], dtype=np.int64)

        rest = skel.rest_site_positions()[skel.layout_sites(layout)]
        floor = min(skel.rest_joint_positions()[:, 1].min(), skel.rest_site_positions()[:, 1].min())
        seg = init.get("depth_segment", [])
        upper = idx(seg[0]) if len(seg) == 2 else np.zeros(0, np.int64)
        lower = idx(seg[1]) if len(seg) == 2 else np.zeros(0, np.int64)
        if len(upper) == 0 or len(lower) == 0:
            raise ValueError(
                f"skeleton '{skel.name}': layout '{layout}' observes neither end of init.depth_segment; "
                "the root depth (Eq. 2) cannot be initialised"
            )
        depth_length = float(np.linalg.norm(rest[upper].mean(0) - rest[lower].mean(0)))
        pairs = [(where[a], where[b]) for a, b in init.get("left_right", []) if a in where and b in where]
        root = idx(init.get("root", []))
        if len(root) == 0:
            root = lower
        return cls(
            root=root,
            upper=upper,
            lower=lower,
            ground=idx(init.get("ground", [])),
            top=idx(init.get("top", [])),
            lr_pairs=np.array(pairs, dtype=np.int64).reshape(-1, 2),
            rest_height=rest[:, 1] - floor,
            rest_kp=rest,
            depth_length=depth_length,
        )


def group_mean(px: np.ndarray, weight: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Confidence-weighted mean of keypoint group ``idx``.

    Args:
        px: [N, K, 2]; weight: [N, K] (0 for keypoints not to use).
    Returns:
        means [N, 2] and a validity mask [N] (some weight in the group).
    """
    if len(idx) == 0:
        return np.zeros((px.shape[0], 2)), np.zeros(px.shape[0], dtype=bool)
    w = weight[:, idx]
    s = w.sum(1)
    m = np.einsum("nk,nkc->nc", w, px[:, idx]) / np.maximum(s, 1e-12)[:, None]
    return m, s > 0


def size_from_ground(
    camera: Camera, px: np.ndarray, weight: np.ndarray, roles: LayoutRoles, prior: float, bounds: tuple[float, float]
) -> np.ndarray:
    """Object size [m] per candidate from the ground plane (needs extrinsics); NaN where it cannot be read.

    The ground keypoints are back-projected onto the horizontal plane at their rest height, the top keypoints'
    ray is met with the vertical line through that foot point, and the top's height is divided by its rest height.
    Two fixed-point passes correct for the ground keypoints' own height above the floor (ankles are 0.039 H up).
    """
    N = px.shape[0]
    out = np.full(N, np.nan)
    if not camera.has_extrinsics or len(roles.ground) == 0 or len(roles.top) == 0 or N == 0:
        return out
    g2d, gok = group_mean(px, weight, roles.ground)
    t2d, tok = group_mean(px, weight, roles.top)
    wg, wt = weight[:, roles.ground], weight[:, roles.top]
    g_frac = (wg * roles.rest_height[roles.ground]).sum(1) / np.maximum(wg.sum(1), 1e-12)
    t_frac = (wt * roles.rest_height[roles.top]).sum(1) / np.maximum(wt.sum(1), 1e-12)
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


def root_from_torso(
    camera: Camera,
    px: np.ndarray,
    weight: np.ndarray,
    roles: LayoutRoles,
    size: np.ndarray,
    depth_fraction: float | None,
) -> np.ndarray:
    """Root positions [N, 3] in the camera frame by Eq. 2 (depth from the torso's pixel length) and Eq. 3.

    z = H_trs3D · f / H_trs2D with H_trs3D = depth_fraction · size (the skeleton's own torso when None), then the
    2D root (mid-hip) is back-projected at that depth.
    """
    up, _ = group_mean(px, weight, roles.upper)
    lo, _ = group_mean(px, weight, roles.lower)
    root2d, _ = group_mean(px, weight, roles.root)
    frac = roles.depth_length if depth_fraction is None else depth_fraction
    h2d = np.maximum(np.linalg.norm(up - lo, axis=1), 1.0)
    z = frac * size * camera.focal / h2d
    return camera.rays(root2d) * z[:, None]


def facing_bases(
    camera: Camera,
    root: np.ndarray,
    px: np.ndarray,
    weight: np.ndarray,
    roles: LayoutRoles,
    size: np.ndarray,
    yaw_steps: int = 16,
) -> np.ndarray:
    """Body→camera rotations (quaternions x, y, z, w), [N, 4], that stand each new object up and face it.

    Up is world up (or image up without extrinsics). The heading is the best of ``yaw_steps`` headings about up,
    scored by how well the rest pose placed at ``root`` reprojects onto the visible keypoints (a robust mean
    error). This resolves facing the camera from facing away (left and right swap sides in the image) and finds
    people seen side-on, where a left/right rule alone is blind. The paper starts every object at a zero pose.
    """
    N = root.shape[0]
    if N == 0:
        return np.zeros((0, 4))
    up = camera.up_cam
    toward = -root - (-root @ up)[:, None] * up[None]
    norm = np.linalg.norm(toward, axis=1)
    toward = np.where(norm[:, None] > 1e-9, toward / np.maximum(norm, 1e-12)[:, None], np.array([0.0, 0.0, -1.0]))
    side = np.cross(np.broadcast_to(up, toward.shape), toward)
    yaw = 2 * np.pi * np.arange(yaw_steps) / yaw_steps
    # forward(ψ) = cos ψ · toward + sin ψ · side, for every candidate and heading: [N, Y, 3]
    fwd = np.cos(yaw)[None, :, None] * toward[:, None] + np.sin(yaw)[None, :, None] * side[:, None]
    upb = np.broadcast_to(up, fwd.shape)
    left = np.cross(upb, fwd)
    R = np.stack([left, upb, fwd], axis=-1)  # [N, Y, 3, 3], columns body x, y, z
    rest = roles.rest_kp[None, None] * size[:, None, None, None]  # [N, 1, K, 3]
    x = root[:, None, None] + np.einsum("nyab,nykb->nyka", R, np.broadcast_to(rest, (N, yaw_steps) + rest.shape[2:]))
    proj = camera.project(x)
    err = np.linalg.norm(proj - px[:, None], axis=-1)  # [N, Y, K]
    scale = np.maximum(camera.focal * size / np.maximum(root[:, 2], 0.1), 1.0)[:, None, None]
    robust = np.minimum(err / scale, 0.25)
    w = weight[:, None]
    score = np.einsum("nyk,nyk->ny", np.broadcast_to(w, robust.shape), robust) / np.maximum(w.sum(-1), 1e-9)
    best = np.argmin(score, axis=1)
    return Rotation.from_matrix(R[np.arange(N), best]).as_quat()
