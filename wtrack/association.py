"""Association of tracks to detections (paper §4.3, Eq. 4) with the Hungarian method and gating."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

INFEASIBLE = 1.0e6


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
            weighted mean distance. With a crowd only nearby pairs are then computed keypoint by keypoint
            (128 tracks × 128 candidates: about 1 instead of 14 ms).
    Returns:
        cost [T, M], dimensionless (0.1 = a mean error of a tenth of the person's size).
    """
    T, M = len(pred_px), len(det_px)
    size = np.maximum(track_size_px, 1.0)
    wsum = np.maximum(det_w.sum(1), 1e-9)  # [M]
    if not np.isfinite(limit) or T * M <= 64:
        dist = np.hypot(pred_px[:, None, :, 0] - det_px[None, :, :, 0], pred_px[:, None, :, 1] - det_px[None, :, :, 1])
        return np.einsum("tmk,mk->tm", dist, det_w) / (wsum[None] * size[:, None])
    # Centroids of each track's prediction under each candidate's weights [T, M, 2], and the candidates' own.
    c_pred = np.stack([pred_px[..., d] @ det_w.T for d in range(2)], axis=-1) / wsum[None, :, None]
    c_det = np.einsum("mk,mkd->md", det_w, det_px) / wsum[:, None]
    cost = np.hypot(c_pred[..., 0] - c_det[None, :, 0], c_pred[..., 1] - c_det[None, :, 1]) / size[:, None]
    t, m = np.nonzero(cost <= limit)
    if len(t):
        d = np.hypot(pred_px[t, :, 0] - det_px[m, :, 0], pred_px[t, :, 1] - det_px[m, :, 1])  # [n, K]
        cost[t, m] = (d * det_w[m]).sum(1) / (wsum[m] * size[t])
    return cost


def associate(cost: np.ndarray, gate: float) -> tuple[list[tuple[int, int]], list[int], list[int]]:
    """Minimum-cost one-to-one matching with pairs above ``gate`` refused.

    Returns:
        (matches as (track, detection) pairs, unmatched detections, unmatched tracks).
    """
    T, M = cost.shape
    if T == 0 or M == 0:
        return [], list(range(M)), list(range(T))
    c = np.where(np.isfinite(cost) & (cost <= gate), cost, INFEASIBLE)
    rows, cols = linear_sum_assignment(c)
    matches = [(int(r), int(k)) for r, k in zip(rows, cols, strict=True) if c[r, k] < INFEASIBLE]
    mt = {r for r, _ in matches}
    md = {k for _, k in matches}
    return matches, [m for m in range(M) if m not in md], [t for t in range(T) if t not in mt]
