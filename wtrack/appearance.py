"""Appearance descriptors of detected people: colour histograms of the torso and the upper legs (nothing to download).

A descriptor is two parts of ``PART_BINS`` each — the torso (the shoulders-hips quadrilateral, shrunk toward its
centre so that the background and the arms at its edges count less) and the upper legs (hips to knees) — each a
hue × saturation histogram of the coloured pixels plus a brightness histogram of the grey ones (dark jackets, white
shirts), normalised to sum 1, or all zero where the part is not visible. Two descriptors are compared by the
Hellinger distance averaged over the parts both show (0 = the same colours, 1 = none in common). The tracker keeps a
slowly updated descriptor per track (:class:`wtrack.Tracker`); :class:`wtrack.io.detector.PoseDetector` computes them
for every frame it detects on.
"""

from __future__ import annotations

import cv2
import numpy as np

HUE_BINS, SAT_BINS, GREY_BINS = 8, 3, 4
PART_BINS = HUE_BINS * SAT_BINS + GREY_BINS
PARTS = 2
SIZE = PARTS * PART_BINS
"""Length of one descriptor."""

_GREY_SAT = 50  # below this saturation (of 255) a pixel's hue is noise: it counts by brightness instead
_SHRINK = 0.2  # the torso polygon is shrunk by this fraction toward its centre
_MIN_PIXELS = 40  # a part with fewer pixels is not visible enough to describe


def _names(layout_names: list[str]) -> dict[str, int]:
    return {n: i for i, n in enumerate(layout_names)}


def _polygons(px: np.ndarray, ok: np.ndarray, idx: dict[str, int]) -> list[np.ndarray | None]:
    """The torso and upper-leg polygons [n, 2] of one person, None where their keypoints are missing."""

    def pts(*names):
        ii = [idx.get(n) for n in names]
        if any(i is None or not ok[i] for i in ii):
            return None
        return px[ii]

    out: list[np.ndarray | None] = []
    torso = pts("l_shoulder", "r_shoulder", "r_hip", "l_hip")
    if torso is not None:
        c = torso.mean(0)
        torso = c + (1 - _SHRINK) * (torso - c)
    out.append(torso)
    hips, knees = pts("l_hip", "r_hip"), pts("l_knee", "r_knee")
    if hips is not None and knees is not None:
        out.append(np.array([hips[0], hips[1], knees[1], knees[0]]))
    else:
        out.append(None)
    return out


def _histogram(hsv: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """One part's normalised histogram from an HSV crop and its mask (uint8)."""
    sel = hsv[mask > 0]
    if len(sel) < _MIN_PIXELS:
        return np.zeros(PART_BINS)
    h, s, v = sel[:, 0].astype(np.int32), sel[:, 1].astype(np.int32), sel[:, 2].astype(np.int32)
    hb = np.minimum(h * HUE_BINS // 180, HUE_BINS - 1)
    sb = np.clip((s - _GREY_SAT) * SAT_BINS // (256 - _GREY_SAT), 0, SAT_BINS - 1)
    grey = HUE_BINS * SAT_BINS + np.minimum(v * GREY_BINS // 256, GREY_BINS - 1)
    hist = np.bincount(np.where(s >= _GREY_SAT, hb * SAT_BINS + sb, grey), minlength=PART_BINS).astype(np.float64)
    return hist / hist.sum()


def describe(image: np.ndarray, keypoints: np.ndarray, confidence: np.ndarray, layout_names: list[str],
             threshold: float = 0.3) -> np.ndarray:  # fmt: skip
    """Appearance descriptors of N people in one BGR image.

    Args:
        image: the frame, BGR uint8, [H, W, 3].
        keypoints: [N, K, 2] pixel coordinates of the layout's keypoints.
        confidence: [N, K]; a keypoint below ``threshold`` counts as missing.
        layout_names: the layout's keypoint names (``l_shoulder``, ``r_hip``, ``l_knee``, ...).
    Returns:
        [N, SIZE] descriptors (a part's bins all zero where it is not visible).
    """
    N = len(keypoints)
    out = np.zeros((N, SIZE))
    if N == 0:
        return out
    idx = _names(layout_names)
    H, W = image.shape[:2]
    for n in range(N):
        ok = (confidence[n] >= threshold) & np.all(np.isfinite(keypoints[n]), axis=-1)
        for p, poly in enumerate(_polygons(keypoints[n], ok, idx)):
            if poly is None:
                continue
            lo = np.clip(np.floor(poly.min(0)).astype(int), 0, [W, H])
            hi = np.clip(np.ceil(poly.max(0)).astype(int) + 1, 0, [W, H])
            if np.any(hi - lo < 2):
                continue
            crop = image[lo[1] : hi[1], lo[0] : hi[0]]
            mask = np.zeros(crop.shape[:2], np.uint8)
            cv2.fillConvexPoly(mask, np.round(poly - lo).astype(np.int32), 1)
            out[n, p * PART_BINS : (p + 1) * PART_BINS] = _histogram(cv2.cvtColor(crop, cv2.COLOR_BGR2HSV), mask)
    return out


def distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hellinger distance between descriptors, averaged over the parts both show: a [T, SIZE] × b [M, SIZE] →
    [T, M] in [0, 1]; NaN where no part is shown by both."""
    a = np.asarray(a, dtype=np.float64).reshape(len(a), PARTS, PART_BINS)
    b = np.asarray(b, dtype=np.float64).reshape(len(b), PARTS, PART_BINS)
    sa, sb = np.sqrt(np.maximum(a, 0)), np.sqrt(np.maximum(b, 0))
    bc = np.einsum("tpk,mpk->tmp", sa, sb)  # Bhattacharyya coefficient per part
    shown = (a.sum(-1) > 0)[:, None, :] & (b.sum(-1) > 0)[None, :, :]
    d = np.sqrt(np.clip(1.0 - bc, 0.0, 1.0))
    n = shown.sum(-1)
    with np.errstate(invalid="ignore"):
        return np.where(n > 0, (d * shown).sum(-1) / np.maximum(n, 1), np.nan)
