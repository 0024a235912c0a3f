"""BVH export, one file per track.

Units: centimetres. Axes: Y up (BVH convention): x_bvh = x_world, y_bvh = z_world, z_bvh = −y_world, with the
world of :meth:`Recording.stage_transform`. Channels: the root has ``Xposition Yposition Zposition Zrotation
Xrotation Yrotation``, every other joint with children ``Zrotation Xrotation Yrotation`` (intrinsic Z·X·Y, degrees,
the CMU convention). Leaf joints become ``End Site``s. Offsets are the personalised skeleton's rest bones; with all
channels zero the skeleton stands in its body frame (left = +x, up = +y, forward = +z).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..record import Recording, Track
from .common import atomic_path

CM = 100.0
BVH_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
CHANNEL_ORDER = "ZXY"


def _children(parent: np.ndarray) -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {j: [] for j in range(len(parent))}
    for j in range(1, len(parent)):
        kids[int(parent[j])].append(j)
    return kids


def _fmt(v) -> str:
    return " ".join(f"{x:.6f}" for x in v)


def bvh_text(recording: Recording, track: Track) -> str:
    """The BVH document of one track (every input frame from its first to its last)."""
    skel = recording.skeleton
    kids = _children(skel.joint_parent)
    offsets = recording.bone_offsets(track) * CM
    lines: list[str] = ["HIERARCHY"]
    animated: list[int] = []

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        if j == 0:
            lines.append(f"ROOT {skel.joint_names[j]}")
        else:
            lines.append(f"{pad}JOINT {skel.joint_names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {_fmt(offsets[j])}")
        if j == 0:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            lines.append(f"{pad}  CHANNELS 3 Zrotation Xrotation Yrotation")
        animated.append(j)
        for c in kids[j]:
            if kids[c]:
                emit(c, depth + 1)
            else:
                lines.append(f"{pad}  End Site")
                lines.append(pad + "  {")
                lines.append(f"{pad}    OFFSET {_fmt(offsets[c])}")
                lines.append(pad + "  }")
        lines.append(pad + "}")

    emit(0, 0)
    A, b = recording.stage_transform()
    pos, rot = recording.skeleton_pose(track)
    root_rot = np.einsum("ab,bc,fcd->fad", BVH_FROM_WORLD, A, rot[:, 0])
    root_pos = (pos[:, 0] @ A.T + b) @ BVH_FROM_WORLD.T * CM
    par = skel.joint_parent[animated[1:]]
    local = np.einsum("fjba,fjbc->fjac", rot[:, par], rot[:, animated[1:]])
    eul_root = Rotation.from_matrix(root_rot).as_euler(CHANNEL_ORDER, degrees=True)
    F = len(pos)
    eul = Rotation.from_matrix(local.reshape(-1, 3, 3)).as_euler(CHANNEL_ORDER, degrees=True).reshape(F, -1)
    values = np.concatenate([root_pos, eul_root, eul], axis=1)
    # One row per input frame of the track's span: where it was dormant (unseen, before being recognised again)
    # the last pose is held, so the motion keeps its timing.
    frames = np.asarray(track.frames)
    timeline = np.array([f for f in recording.frame_indices if frames[0] <= f <= frames[-1]] or frames)
    values = values[np.searchsorted(frames, timeline, side="right") - 1]
    F = len(values)
    lines += ["MOTION", f"Frames: {F}", f"Frame Time: {1.0 / recording.fps:.8f}"]
    lines += [_fmt(row) for row in values]
    return "\n".join(lines) + "\n"


def to_bvh(recording: Recording, directory: str | Path, *, prefix: str = "person") -> list[Path]:
    """Write ``<directory>/<prefix>_<id>.bvh`` for every track, and ``index.json`` saying where each starts
    (atomically). Returns the BVH paths.

    BVH has no field for a start time, so a track that enters late would lose its place on the video's timeline:
    ``index.json`` (``wtrack.bvh-index/1``) gives, per file, the track id, the input frame number of its first
    BVH frame, its frame count and the frame rate (docs/FORMATS.md).
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    out, entries = [], []
    first = recording.frame_range[0]
    for track in sorted(recording.tracks.values(), key=lambda t: t.id):
        p = d / f"{prefix}_{track.id}.bvh"
        text = bvh_text(recording, track)
        with atomic_path(p) as tmp:
            tmp.write_text(text)
        out.append(p)
        frames = int(text.split("Frames: ", 1)[1].split("\n", 1)[0])
        entries.append({"file": p.name, "id": track.id, "first_frame": int(track.frames[0]), "frames": frames,
                        "start_seconds": (int(track.frames[0]) - first) / recording.fps})  # fmt: skip
    index = {"format": "wtrack.bvh-index/1", "fps": recording.fps, "first_input_frame": first, "files": entries}
    with atomic_path(d / "index.json") as tmp:
        tmp.write_text(json.dumps(index, indent=1) + "\n")
    return out
