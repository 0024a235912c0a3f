"""Which keypoints of a layout play which part in starting a track (root, torso ends, left/right pairs, ground
contact, top), with their rest geometry. The roles are data from the skeleton file's ``init`` section, so neither
sizing nor placement is human-specific."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skeleton import Skeleton


@dataclass
class LayoutRoles:
    """Layout indices (into the K keypoints) of the initialisation roles, with their rest geometry.

    Attributes:
        root, upper, lower, ground, top: keypoint indices of each group (may be empty).
        lr_pairs: [n, 2] (left, right) keypoint index pairs.
        upright: keypoint groups on the vertical axis of the upright object, bottom to top (may be empty; a group
            whose keypoints the layout lacks is left out).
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
    upright: list[np.ndarray]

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
                f"{skel.path or skel.name}: layout '{layout}' observes neither end of init.depth_segment; "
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
            upright=[g for g in (idx(grp) for grp in init.get("upright", [])) if len(g)],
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
