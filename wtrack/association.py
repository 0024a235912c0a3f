"""Association of tracks to detections (paper §4.3, Eq. 4) with the Hungarian method and gating."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

INFEASIBLE = 1.0e6


DENSE_FRACTION = 0.1
"""Where more than this fraction of the pairs may pass the limit (a dense crowd), every pair is computed at once,
in blocks: cheaper than gathering the pairs one by one (128 × 128 with 70% near: 3 against 10 ms a call)."""
DENSE_BLOCK = 1 << 22
"""Elements (pairs × keypoints) per block of the dense computation (16 MB of float32 per temporary)."""


def pair_distances(a_px: np.ndarray, b_px: np.ndarray) -> np.ndarray:
    """Keypoint distances [px] of every pair, float32: ``a_px`` [A, K, 2] against ``b_px`` [B, K, 2] → [A, B, K].
    float32 because a cost compared with a gate needs no more, and it halves the memory traffic."""
    ax, ay = (np.ascontiguousarray(a_px[..., d], dtype=np.float32) for d in range(2))
    bx, by = (np.ascontiguousarray(b_px[..., d], dtype=np.float32) for d in range(2))
    dx = ax[:, None, :] - bx[None]
    dy = ay[:, None, :] - by[None]
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


def association_cost(
    pred_px: np.ndarray, track_size_px: np.ndarray, det_px: np.ndarray, det_w: np.ndarray, limit: float = np.inf
) -> np.ndarray:
    """Eq. 4 normalised: confidence-weighted mean keypoint distance over the track's projected size.

    Args:
        pred_px: predicted keypoints of T tracks [px], shape [T, K, 2].
        track_size_px: each track's projected size [px], shape [T].
        det_px: M candidates' keypoints [px], shape [M, K, 2].
        det_w: their confidences (0 = missing), shape [M, K].
        limit: pairs whose cost surely exceeds this get a lower bound of their cost instead (still above
            ``limit``): the distance of the two weighted keypoint centroids over the size, which is at most the
            weighted mean distance. With a sparse crowd only nearby pairs are then computed keypoint by keypoint;
            where many pairs are near (DENSE_FRACTION), all are computed at once.
    Returns:
        cost [T, M], dimensionless (0.1 = a mean error of a tenth of the person's size), float64 (computed in
        float32: relative error ~1e-7).
    """
    T, M = len(pred_px), len(det_px)
    size = np.maximum(track_size_px, 1.0)
    wsum = np.maximum(det_w.sum(1), 1e-9)  # [M]
    if T == 0 or M == 0:
        return np.zeros((T, M))
    w32 = det_w.astype(np.float32)
    if np.isfinite(limit) and T * M > 64:
        # Centroids of each track's prediction under each candidate's weights [T, M, 2], and the candidates' own.
        c_pred = np.stack([pred_px[..., d] @ det_w.T for d in range(2)], axis=-1) / wsum[None, :, None]
        c_det = np.einsum("mk,mkd->md", det_w, det_px) / wsum[:, None]
        cost = np.hypot(c_pred[..., 0] - c_det[None, :, 0], c_pred[..., 1] - c_det[None, :, 1]) / size[:, None]
        t, m = np.nonzero(cost <= limit)
        if len(t) <= DENSE_FRACTION * T * M:
            if len(t):
                a = pred_px[t].astype(np.float32)
                b = det_px[m].astype(np.float32)
                d = np.sqrt(np.square(a[..., 0] - b[..., 0]) + np.square(a[..., 1] - b[..., 1]))  # [n, K]
                cost[t, m] = (d * w32[m]).sum(1) / (wsum[m] * size[t])
            return cost
    out = np.empty((T, M))
    step = max(1, DENSE_BLOCK // max(M * pred_px.shape[1], 1))
    for a in range(0, T, step):
        out[a : a + step] = np.einsum("tmk,mk->tm", pair_distances(pred_px[a : a + step], det_px), w32)
    return out / (wsum[None] * size[:, None])


def overlap_cost(kp: np.ndarray, w: np.ndarray, size_px: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Eq. 4 between the fitted keypoints of pairs of tracks, over the keypoints both observe: the weighted mean
    distance (weights: the smaller confidence) over track i's size.

    Args:
        kp: the tracks' fitted keypoints [px], [n, K, 2]; w: their confidences, [n, K]; size_px: their projected
            sizes [px], [n].
        i, j: the pairs, [p] each.
    Returns:
        [p], dimensionless.
    """
    n = len(kp)
    # A dense crowd: every pair at once (see association_cost), while its [n, n, K] temporaries stay small.
    if len(i) > DENSE_FRACTION * n * n and n * n * kp.shape[1] <= 4 * DENSE_BLOCK:
        ws = w.astype(np.float32)
        both = np.minimum(ws[:, None], ws[None])  # [n, n, K]
        d = pair_distances(kp, kp)
        d *= both
        return d.sum(-1)[i, j] / np.maximum(both.sum(-1)[i, j], 1e-9) / size_px[i]
    both = np.minimum(w[i], w[j])  # [p, K]
    d = np.hypot(kp[i, :, 0] - kp[j, :, 0], kp[i, :, 1] - kp[j, :, 1])
    return (both * d).sum(-1) / np.maximum(both.sum(-1), 1e-9) / size_px[i]


def associate(cost: np.ndarray, gate: float, miss: float | None = None) -> tuple[list[tuple[int, int]], list[int],
                                                                               list[int]]:  # fmt: skip
    """Minimum-cost one-to-one matching with pairs above ``gate`` refused.

    ``miss``: what leaving a track unmatched costs. Without it every track that can be matched is (the matching
    with the most pairs wins, then the cheapest): two tracks whose own candidates are far off one frame take each
    other's, within the gate, rather than one going unmatched. With it each track may stay unmatched at that cost
    instead: a pair is made only where it is worth more than the miss (each track is given its own dummy column).

    Returns:
        (matches as (track, detection) pairs, unmatched detections, unmatched tracks).
    """
    T, M = cost.shape
    if T == 0 or M == 0:
        return [], list(range(M)), list(range(T))
    c = np.where(np.isfinite(cost) & (cost <= gate), cost, INFEASIBLE)
    if miss is not None:
        dummy = np.full((T, T), INFEASIBLE)
        np.fill_diagonal(dummy, float(miss))
        c = np.concatenate([c, dummy], axis=1)
    rows, cols = linear_sum_assignment(c)
    matches = [(int(r), int(k)) for r, k in zip(rows, cols, strict=True) if k < M and c[r, k] < INFEASIBLE]
    mt = {r for r, _ in matches}
    md = {k for _, k in matches}
    return matches, [m for m in range(M) if m not in md], [t for t in range(T) if t not in mt]
