"""A BVH reader: any channel set and rotation order, units detected, world joint trajectories.

Positions come out in metres in wtrack's world frame (Z up): x_w = x_bvh, y_w = −z_bvh, z_w = y_bvh for the usual
Y-up BVH.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

# Candidate units → metres; the one that makes the performer 1.3–2.2 m tall wins.
UNIT_SCALES = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.056444}
WORLD_FROM_BVH = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


@dataclass
class BVH:
    """A parsed BVH clip.

    Attributes:
        names: joint names (End Sites as ``<parent>_end``); parents: parent index per joint (-1 root).
        offsets: rest offsets in file units, [J, 3]; channels: per joint, its channel names.
        motion: channel values per frame, [F, C]; frame_time: seconds per frame.
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[list[str]]
    motion: np.ndarray
    frame_time: float
    path: str = ""

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def index(self, name: str) -> int:
        return self.names.index(name)

    def global_transforms(self, frames: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """World positions [F, J, 3] (file units, BVH axes) and rotations [F, J, 3, 3] of every joint."""
        mot = self.motion if frames is None else self.motion[frames]
        F, J = mot.shape[0], len(self.names)
        pos = np.zeros((F, J, 3))
        rot = np.zeros((F, J, 3, 3))
        col = 0
        for j in range(J):
            ch = self.channels[j]
            vals = mot[:, col : col + len(ch)]
            col += len(ch)
            t = np.broadcast_to(self.offsets[j], (F, 3)).copy()
            rnames = [c for c in ch if c.lower().endswith("rotation")]
            if rnames:
                order = "".join(c[0].upper() for c in rnames)
                ang = np.stack([vals[:, ch.index(c)] for c in rnames], axis=1)
                r = Rotation.from_euler(order, ang, degrees=True).as_matrix()
            else:
                r = np.broadcast_to(np.eye(3), (F, 3, 3))
            for c in ch:
                if c.lower().endswith("position"):
                    # Position channels replace the offset (the BVH convention for roots and Bandai's joints).
                    t[:, "XYZ".index(c[0].upper())] = vals[:, ch.index(c)]
            p = self.parents[j]
            if p < 0:
                pos[:, j], rot[:, j] = t, r
            else:
                pos[:, j] = pos[:, p] + np.einsum("fab,fb->fa", rot[:, p], t)
                rot[:, j] = rot[:, p] @ r
        return pos, rot


def read_bvh(path: str | Path) -> BVH:
    """Parse a BVH file. Raises ValueError with the path on malformed input."""
    p = Path(path)
    try:
        tokens = p.read_text().split()
    except OSError as e:
        raise ValueError(f"{p}: cannot read: {e.strerror or e}") from None
    names, parents, offsets, channels, stack = [], [], [], [], []
    i = 0
    try:
        if tokens[0] != "HIERARCHY":
            raise ValueError("does not start with HIERARCHY")
        i = 1
        while tokens[i] != "MOTION":
            t = tokens[i]
            if t in ("ROOT", "JOINT"):
                names.append(tokens[i + 1])
                parents.append(stack[-1] if stack else -1)
                offsets.append(np.zeros(3))
                channels.append([])
                i += 2
            elif t == "End":
                names.append(f"{names[stack[-1]]}_end")
                parents.append(stack[-1])
                offsets.append(np.zeros(3))
                channels.append([])
                i += 2
            elif t == "{":
                stack.append(len(names) - 1)
                i += 1
            elif t == "}":
                stack.pop()
                i += 1
            elif t == "OFFSET":
                offsets[-1] = np.array([float(x) for x in tokens[i + 1 : i + 4]])
                i += 4
            elif t == "CHANNELS":
                n = int(tokens[i + 1])
                channels[-1] = tokens[i + 2 : i + 2 + n]
                i += 2 + n
            else:
                raise ValueError(f"unexpected token {t!r}")
        frames = int(tokens[i + 2])
        frame_time = float(tokens[i + 5])
        motion = np.array(tokens[i + 6 :], dtype=np.float64)
    except (IndexError, ValueError) as e:
        raise ValueError(f"{p}: malformed BVH ({e})") from None
    C = sum(len(c) for c in channels)
    if motion.size != frames * C:
        raise ValueError(f"{p}: malformed BVH: {motion.size} motion values for {frames} frames × {C} channels")
    return BVH(names, np.array(parents), np.array(offsets), channels, motion.reshape(frames, C), frame_time, str(p))


def detect_scale(bvh: BVH, head: str, feet: list[str]) -> tuple[str, float]:
    """The unit (name, metres per unit) that makes the performer's standing extent 1.3–2.2 m."""
    pos, _ = bvh.global_transforms(np.arange(0, min(len(bvh.motion), 60)))
    h = float(np.median(pos[:, bvh.index(head), 1] - np.min(pos[:, [bvh.index(f) for f in feet], 1], axis=1)))
    # The head joint sits ~0.85-0.9 of stature above the floor.
    stature = h / 0.87
    best = min(UNIT_SCALES.items(), key=lambda kv: abs(np.log(stature * kv[1] / 1.72)))
    if not 1.2 <= stature * best[1] <= 2.3:
        raise ValueError(f"{bvh.path}: cannot tell the units (performer would be {stature * best[1]:.2f} m)")
    return best
