"""Association of tracks to detections (paper §4.3, Eq. 4) with the Hungarian method and gating."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

INFEASIBLE = 1.0e6


def association_cost(
    pred_px: np.ndarray, track_size_px: np.ndarray, det_px: np.ndarray, det_w: np.ndarray
) -> np.ndarray:
    """Eq. 4 normalised: confidence-weighted mean keypoint distance over the track's projected size.

    Args:
        pred_px: predicted keypoints of T tracks [px], shape [T, K, 2].
        track_size_px: each track's projected size [px], shape [T].
        det_px: M candidates' keypoints [px], shape [M, K, 2].
        det_w: their confidences (0 = missing), shape [M, K].
    Returns:
        cost [T, M], dimensionless (0.1 = a mean error of a tenth of the person's size).
    """
    dist = np.linalg.norm(pred_px[:, None] - det_px[None], axis=-1)  # [T, M, K]
    w = det_w[None]
    num = np.einsum("tmk,tmk->tm", np.broadcast_to(w, dist.shape), dist)
    den = np.maximum(det_w.sum(1), 1e-9)[None] * np.maximum(track_size_px, 1.0)[:, None]
    return num / den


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
