"""The result JSON, ``"format": "wtrack.tracks/1"`` (a user-facing contract: see docs/FORMATS.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..record import Recording
from .common import atomic_path

FORMAT = "wtrack.tracks/1"


def _r(a: np.ndarray, nd: int = 5) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def _frame_pixels(cam, kps: np.ndarray, rotations: list[np.ndarray | None]) -> np.ndarray:
    """A track's reprojected keypoints [n, K, 2] (pinhole pixels of ``cam``) in each frame's own camera: turned by
    that frame's rotation (x_frame = R · x_camera) where it has one (``Camera.unrotate`` with Rᵀ, all frames at
    once); rays turned behind the camera, and frames without a rotation, keep ``cam``'s pixels."""
    if all(r is None for r in rotations):
        return kps
    inv = np.stack([np.eye(3) if r is None else np.asarray(r, dtype=np.float64).T for r in rotations])
    turned, ahead = cam.unrotate(kps, inv)
    return np.where(ahead[..., None], turned, kps)


def _frame(index: int, persons: list, rotations: dict) -> dict:
    out = {"index": index}
    if index in rotations:
        out["camera_rotation"] = _r(Rotation.from_matrix(rotations[index]).as_quat(), 6)
    out["persons"] = persons
    return out


def to_json(recording: Recording, path: str | Path, *, extra: dict | None = None, chunk: int = 128) -> Path:
    """Write ``recording`` as wtrack.tracks/1 JSON (atomically). Returns the path.

    Per frame: ``index`` (the input's frame number) and ``persons`` with ``id``, ``status``, ``height`` [m],
    ``confidence``, ``joints_cam`` [m, camera frame], ``joints_world`` [m, Z up] when the camera has extrinsics,
    and ``keypoints_2d`` [px, the fit's pinhole pixels]. A turning camera's frames carry ``camera_rotation``: the
    frame's camera orientation relative to ``camera`` as a unit quaternion (x, y, z, w), x_frame = R · x_camera;
    their ``keypoints_2d`` are that frame's own pixels (turned from ``camera``'s, as the input's are), the joints
    ``camera``'s.
    ``extra`` adds top-level fields (e.g. run statistics).

    Written ``chunk`` frames at a time, straight to the file: memory does not grow with the recording's length
    (with a spooled :class:`Recording`, nothing of it is held in memory either).
    """
    skel = recording.skeleton
    cam = recording.camera
    tracks = sorted(recording.tracks.values(), key=lambda t: t.id)
    heights = {t.id: round(recording.stature(t), 4) for t in tracks}
    head = {
        "format": FORMAT,
        "fps": recording.fps,
        "skeleton": skel.name,
        "layout": recording.layout,
        "keypoint_names": list(skel.layouts[recording.layout]),
        "joint_names": list(skel.joint_names),
        "joint_parents": [int(p) for p in skel.joint_parent],
        "units": "metres; camera frame x right, y down, z forward; world frame Z up, floor z = 0",
        "camera": cam.to_dict(),
        "tracks": [{"id": t.id, "height": heights[t.id], "first": t.frames[0], "last": t.frames[-1]} for t in tracks],
    }
    extra = dict(extra or {})
    head.update({k: extra.pop(k) for k in list(extra) if k in head})  # overrides in place, the rest after frames
    frames_of = {t.id: np.asarray(t.frames, dtype=np.int64) for t in tracks}
    rotations = recording.rotations
    every = np.unique(np.concatenate([np.asarray(recording.frame_indices, dtype=np.int64)]
                                     + list(frames_of.values())))  # fmt: skip
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        f.write(json.dumps(head, separators=(",", ":"))[:-1] + ',"frames":[')
        for c in range(0, len(every), chunk):
            block = every[c : c + chunk]
            by_frame: dict[int, list] = {int(i): [] for i in block}
            for t in tracks:
                tf = frames_of[t.id]
                a, b = np.searchsorted(tf, block[0], "left"), np.searchsorted(tf, block[-1], "right")
                if a == b:
                    continue
                joints, _ = recording.skeleton_pose(t, slice(a, b))
                kps = _frame_pixels(cam, np.asarray(t.keypoints_2d[a:b], dtype=np.float64),
                                    [rotations.get(int(i)) for i in tf[a:b]])  # fmt: skip
                world = cam.cam_to_world(joints) if cam.has_extrinsics else None
                for k in range(b - a):
                    person = {"id": t.id, "status": t.status[a + k], "height": heights[t.id],
                              "confidence": round(float(t.confidence[a + k]), 4),
                              "joints_cam": _r(joints[k])}  # fmt: skip
                    if world is not None:
                        person["joints_world"] = _r(world[k])
                    person["keypoints_2d"] = _r(kps[k], 2)
                    by_frame[int(tf[a + k])].append(person)
            f.write(",".join(json.dumps(_frame(i, by_frame[i], rotations), separators=(",", ":"))
                             for i in by_frame) + ("," if c + chunk < len(every) else ""))  # fmt: skip
        f.write("]")
        for key, value in extra.items():
            f.write("," + json.dumps(key) + ":" + json.dumps(value, separators=(",", ":")))
        f.write("}")
    return Path(path)


def read_json(path: str | Path) -> dict:
    """Read and check a wtrack.tracks/1 file."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read result JSON: {e}") from None
    if doc.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} file (format = {doc.get('format')!r})")
    return doc
