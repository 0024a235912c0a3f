"""Accuracy metrics against ground truth: MPJPE (root-relative), PA-MPJPE, root error, acceleration error,
bone-length and height error, coverage, false tracks and identity switches.

All positions are metres, camera frame; the root is the pelvis (the mid-point of the hip joint centres).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def mpjpe(est: np.ndarray, gt: np.ndarray, root: int = 0) -> np.ndarray:
    """Root-relative mean per-joint position error [m] per frame; inputs [..., J, 3]."""
    e = (est - est[..., root : root + 1, :]) - (gt - gt[..., root : root + 1, :])
    return np.linalg.norm(e, axis=-1).mean(-1)


def procrustes(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``est`` [J, 3] aligned to ``gt`` by the best similarity transform (rotation, scale, translation)."""
    mu_e, mu_g = est.mean(0), gt.mean(0)
    x, y = est - mu_e, gt - mu_g
    u, s, vt = np.linalg.svd(x.T @ y)
    d = np.sign(np.linalg.det(u @ vt))
    D = np.diag([1.0, 1.0, d])
    r = u @ D @ vt
    scale = np.trace(np.diag(s) @ D) / max(np.sum(x * x), 1e-12)
    return scale * x @ r + mu_g


def pa_mpjpe(est: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-joint error [m] after Procrustes alignment; inputs [J, 3]."""
    return float(np.linalg.norm(procrustes(est, gt) - gt, axis=-1).mean())


@dataclass
class PersonFrame:
    frame: int
    truth: int
    track: int
    est: np.ndarray
    gt: np.ndarray


@dataclass
class SequenceScorer:
    """Scores a tracked sequence frame by frame.

    Args:
        joints: indices of the joints scored (the evaluation joints).
        bones: (parent, child) joint index pairs whose lengths are compared.
        sizes: truth size [m] per truth person id (for the height error), optional.
    """

    joints: list[int]
    bones: list[tuple[int, int]] = field(default_factory=list)
    sizes: dict[int, float] = field(default_factory=dict)
    records: list[PersonFrame] = field(default_factory=list)
    visible_frames: int = 0
    covered_frames: int = 0
    false_track_frames: int = 0
    track_frames: int = 0
    switches: int = 0
    _last_track: dict[int, int] = field(default_factory=dict)
    _track_truths: dict[int, set] = field(default_factory=dict)
    _track_size: dict[int, float] = field(default_factory=dict)

    def add(self, frame: int, truth_joints: dict, truth_ids: list[int], fully_visible: set, states) -> None:
        """One frame: truth joints by person id, the truth id of each detection (-1 = false positive), the ids
        fully in view, and the tracker's states (matched through ``state.detection``)."""
        matched: dict[int, int] = {}
        for s in states:
            if s.detection < 0:
                continue
            self.track_frames += 1
            pid = truth_ids[s.detection] if s.detection < len(truth_ids) else -1
            if pid < 0 or pid not in truth_joints:
                self.false_track_frames += 1
                continue
            if pid in matched:  # two tracks on one person: the second is a false track
                self.false_track_frames += 1
                continue
            matched[pid] = s.id
            self._track_truths.setdefault(s.id, set()).add(pid)
            self._track_size[s.id] = s.height
            self.records.append(PersonFrame(frame, pid, s.id, np.asarray(s.joints_cam), truth_joints[pid]))
            prev = self._last_track.get(pid)
            if prev is not None and prev != s.id:
                self.switches += 1
            self._last_track[pid] = s.id
        self.visible_frames += len(fully_visible)
        self.covered_frames += sum(1 for pid in fully_visible if pid in matched)

    def summary(self) -> dict:
        """Aggregate metrics; lengths in mm, ratios in [0, 1] or percent as named."""
        out: dict = {"person_frames": len(self.records)}
        if self.records:
            J = self.joints
            est = np.stack([r.est[J] for r in self.records])
            gt = np.stack([r.gt[J] for r in self.records])
            root_est = np.stack([r.est[0] for r in self.records])
            root_gt = np.stack([r.gt[0] for r in self.records])
            out["mpjpe_mm"] = float(mpjpe(est, gt).mean() * 1e3)
            out["pa_mpjpe_mm"] = float(np.mean([pa_mpjpe(e, g) for e, g in zip(est, gt, strict=True)]) * 1e3)
            out["abs_mpjpe_mm"] = float(np.linalg.norm(est - gt, axis=-1).mean() * 1e3)
            err = np.linalg.norm(root_est - root_gt, axis=-1)
            out["root_mm"] = float(err.mean() * 1e3)
            out["root_pct_depth"] = float(np.mean(err / np.maximum(root_gt[:, 2], 1e-6)) * 100)
            out["accel_mm_per_frame2"] = self._accel()
            if self.bones:
                b = np.array(self.bones)
                le = np.linalg.norm(np.stack([r.est[b[:, 1]] - r.est[b[:, 0]] for r in self.records]), axis=-1)
                lg = np.linalg.norm(np.stack([r.gt[b[:, 1]] - r.gt[b[:, 0]] for r in self.records]), axis=-1)
                out["bone_mm"] = float(np.abs(le - lg).mean() * 1e3)
            if self.sizes:
                h = [abs(self._track_size[t] - self.sizes[next(iter(v))]) for t, v in self._track_truths.items()
                     if len(v) == 1 and next(iter(v)) in self.sizes]  # fmt: skip
                out["height_mm"] = float(np.mean(h) * 1e3) if h else float("nan")
        out["coverage"] = self.covered_frames / self.visible_frames if self.visible_frames else float("nan")
        out["false_track_rate"] = self.false_track_frames / self.track_frames if self.track_frames else 0.0
        out["id_switches"] = self.switches
        out["tracks"] = len(self._track_truths)
        out["persons"] = len({r.truth for r in self.records})
        return out

    def _accel(self) -> float:
        """Mean |second difference of est − second difference of truth| [mm/frame²] over root-relative joints."""
        by: dict[tuple[int, int], list[PersonFrame]] = {}
        for r in self.records:
            by.setdefault((r.truth, r.track), []).append(r)
        errs = []
        J = self.joints
        for rs in by.values():
            rs.sort(key=lambda r: r.frame)
            f = np.array([r.frame for r in rs])
            if len(rs) < 3:
                continue
            e = np.stack([r.est[J] - r.est[0] for r in rs])
            g = np.stack([r.gt[J] - r.gt[0] for r in rs])
            ok = (f[2:] - f[1:-1] == 1) & (f[1:-1] - f[:-2] == 1)
            if not ok.any():
                continue
            ae = e[2:] - 2 * e[1:-1] + e[:-2]
            ag = g[2:] - 2 * g[1:-1] + g[:-2]
            errs.append(np.linalg.norm(ae - ag, axis=-1).mean(-1)[ok])
        return float(np.concatenate(errs).mean() * 1e3) if errs else float("nan")
