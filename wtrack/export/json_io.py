"""The result JSON, ``"format": "wtrack.tracks/1"`` (a user-facing contract: see docs/FORMATS.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..record import Recording
from .common import atomic_path

FORMAT = "wtrack.tracks/1"


def _r(a: np.ndarray, nd: int = 5) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def to_json(recording: Recording, path: str | Path, *, extra: dict | None = None) -> Path:
    """Write ``recording`` as wtrack.tracks/1 JSON (atomically). Returns the path.

    Per frame: ``index`` (the input's frame number) and ``persons`` with ``id``, ``status``, ``height`` [m],
    ``confidence``, ``joints_cam`` [m, camera frame], ``joints_world`` [m, Z up] when the camera has extrinsics,
    and ``keypoints_2d`` [px]. ``extra`` adds top-level fields (e.g. run statistics).
    """
    skel = recording.skeleton
    cam = recording.camera
    by_frame: dict[int, list] = {i: [] for i in recording.frame_indices}
    for t in recording.tracks.values():
        joints, _ = recording.skeleton_pose(t)
        height = round(recording.stature(t), 4)
        for k, f in enumerate(t.frames):
            person = {
                "id": t.id,
                "status": t.status[k],
                "height": height,
                "confidence": round(t.confidence[k], 4),
                "joints_cam": _r(joints[k]),
            }
            if cam.has_extrinsics:
                person["joints_world"] = _r(cam.cam_to_world(joints[k]))
            person["keypoints_2d"] = _r(t.keypoints_2d[k], 2)
            by_frame.setdefault(f, []).append(person)
    doc = {
        "format": FORMAT,
        "fps": recording.fps,
        "skeleton": skel.name,
        "layout": recording.layout,
        "keypoint_names": list(skel.layouts[recording.layout]),
        "joint_names": list(skel.joint_names),
        "joint_parents": [int(p) for p in skel.joint_parent],
        "units": "metres; camera frame x right, y down, z forward; world frame Z up, floor z = 0",
        "camera": cam.to_dict(),
        "tracks": [
            {"id": t.id, "height": round(recording.stature(t), 4), "first": t.frames[0], "last": t.frames[-1]}
            for t in sorted(recording.tracks.values(), key=lambda t: t.id)
        ],
        "frames": [{"index": i, "persons": sorted(by_frame[i], key=lambda p: p["id"])} for i in sorted(set(by_frame))],
    }
    if extra:
        doc.update(extra)
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, separators=(",", ":")))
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
