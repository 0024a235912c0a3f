"""Left/right swaps of a detection's limbs, undone against the track's prediction before the fit.

Pose detectors now and then label a person's left arm or leg as the right one (most often for people seen from
the side or from behind, where the two overlap in the image). The fit term is robust only beyond σ (a tenth of the
person's size), so a swapped pair a few percent of the size apart is followed: the fit reaches each arm to the
other's keypoints, in depth as much as in the image, and the smoothness then keeps the limb where the swap put it
(``wtrack eval``'s 1% of swapped person-frames cost its return scene 7 mm, measured with the noise model's other
draws unchanged).

For each matched track and each side group (arms, legs, face), the detection's pairs are compared with the
projected prediction kept and exchanged; where the exchange is clearly closer the group's keypoints and
confidences are exchanged before the fit. A track's swaps are undone for at most ``SWAP_RUN`` frames in a row: a
persistent swap is a real change (a person turned round faster than the prediction follows) and is then taken.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SIDE_GROUPS = {
    "arm": ("shoulder", "elbow", "wrist", "hand", "thumb", "index", "middle", "ring", "pinky", "finger"),
    "leg": ("hip", "knee", "ankle", "heel", "toe", "foot"),
    "face": ("eye", "ear", "mouth", "cheek"),
}
"""Keywords of the keypoint names of each group swapped together (a detector swaps a limb as a whole)."""

SWAP_SCALE = 0.03
"""The robust cost's scale c as a fraction of the person's projected size: a keypoint this far from where the
prediction has it costs half of one that is far off (ρ(d) = d²/(d² + c²))."""
SWAP_NOISE = 2.0
"""...or this many times the track's keypoint noise (its median reprojection error over its projected size), if
larger: under heavy detector noise a close pair's ends change places by chance."""
SWAP_MARGIN = 0.25
"""The exchange is taken when its cost, per unit of the group's confidence, is lower by this much (ρ is in [0, 1))."""
SWAP_RUN = 3
"""Consecutive frames a track's swaps may be undone before the detection is taken as it is."""


@dataclass(frozen=True)
class SideGroups:
    """A layout's left/right keypoint pairs grouped by limb (:func:`side_groups`).

    Attributes:
        groups: per group its pairs (left, right keypoint index), each [m, 2] int.
        ends_a, ends_b: every group's left indices then right ones, and the opposite side of each, [2M] int.
        member: which group each entry of ``ends_a`` belongs to, one-hot [2M, G].
    """

    groups: tuple[np.ndarray, ...]
    ends_a: np.ndarray
    ends_b: np.ndarray
    member: np.ndarray

    def __len__(self) -> int:
        return len(self.groups)

    def __getitem__(self, g: int) -> np.ndarray:
        return self.groups[g]


def side_groups(names: list[str]) -> SideGroups:
    """The left/right pairs of a layout's keypoint names (``l_X``/``r_X``), grouped by limb (``SIDE_GROUPS``; a
    pair of no group is left out, a group without pairs too)."""
    groups = []
    for words in SIDE_GROUPS.values():
        pairs = [(i, names.index("r_" + n[2:])) for i, n in enumerate(names)
                 if n.startswith("l_") and "r_" + n[2:] in names and any(w in n for w in words)]  # fmt: skip
        if pairs:
            groups.append(np.array(pairs, dtype=np.int64))
    pairs = np.concatenate(groups) if groups else np.zeros((0, 2), dtype=np.int64)
    member = np.zeros((len(pairs), len(groups)))
    member[np.arange(len(pairs)), np.repeat(np.arange(len(groups)), [len(g) for g in groups])] = 1.0
    return SideGroups(tuple(groups), np.concatenate([pairs[:, 0], pairs[:, 1]]),
                      np.concatenate([pairs[:, 1], pairs[:, 0]]), np.concatenate([member, member]))  # fmt: skip


def _rho(d2: np.ndarray, c2: np.ndarray) -> np.ndarray:
    return d2 / (d2 + c2)


def find_swaps(obs: np.ndarray, w: np.ndarray, pred: np.ndarray, extent: np.ndarray, groups: SideGroups,
               noise: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """Which side groups of detections look swapped against their tracks' projected predictions.

    Args:
        obs: detected keypoints [px], [n, K, 2]; w: their confidences (0: missing), [n, K].
        pred: the tracks' projected predictions [px], [n, K, 2].
        extent: the persons' projected sizes [px], [n].
        groups: :func:`side_groups`.
        noise: the tracks' keypoint noise (fraction of the projected size), [n]; None: low.
    Returns:
        [n, G] bool: group g of detection i is swapped.
    """
    n, G = len(obs), len(groups)
    if not n or not G:
        return np.zeros((n, G), dtype=bool)
    a, b = groups.ends_a, groups.ends_b
    wt = w[:, a]
    frac = SWAP_SCALE if noise is None else np.maximum(SWAP_SCALE, SWAP_NOISE * noise)
    c2 = ((frac * np.maximum(extent, 1.0)) ** 2)[:, None]
    keep = _rho(np.sum((obs[:, a] - pred[:, a]) ** 2, axis=-1), c2)
    swap = _rho(np.sum((obs[:, a] - pred[:, b]) ** 2, axis=-1), c2)
    total = wt @ groups.member
    gain = wt * (swap - keep)
    # Both sides must be closer exchanged (a true swap moves the left ends and the right ends alike), and the group
    # by the margin.
    half = len(a) // 2
    sides_agree = (gain[:, :half] @ groups.member[:half] < 0) & (gain[:, half:] @ groups.member[half:] < 0)
    return (total > 0) & sides_agree & (gain @ groups.member + SWAP_MARGIN * total < 0)


def apply_swaps(obs: np.ndarray, w: np.ndarray, swapped: np.ndarray, groups: SideGroups) -> None:
    """Exchange, in place, the left and right keypoints [n, K, 2] and confidences [n, K] of the ``swapped`` [n, G]
    groups."""
    for g, pairs in enumerate(groups.groups):
        rows = np.flatnonzero(swapped[:, g])
        if not len(rows):
            continue
        a, b = pairs[:, 0], pairs[:, 1]
        for arr in (obs, w):
            left = arr[rows[:, None], a[None]].copy()
            arr[rows[:, None], a[None]] = arr[rows[:, None], b[None]]
            arr[rows[:, None], b[None]] = left
