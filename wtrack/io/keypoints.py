"""Readers of 2D keypoints that another detector produced; each yields per-frame Detections with a layout name.

* OpenPose JSON folders: ``*_keypoints.json`` with ``people[].pose_keypoints_2d`` (BODY_25 or COCO-18), frames
  ordered and numbered by the number in the file name;
* COCO results JSON: ``[{"image_id", "keypoints": [x, y, v] * 17, "score"}, ...]``, image_id → frame;
* wtrack NPZ: ``frames`` [M] int, ``keypoints`` [M, K, 2], ``confidence`` [M, K], ``layout``, optional ``fps``.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..files import load_json
from ..types import Detections

OPENPOSE_LAYOUTS = {25: "body25", 18: "coco18"}
MAX_FRAME = 2**31 - 1
"""Largest frame number an input may carry (USD's frame range and most tools count frames in 32 bits)."""
COCO_LAYOUTS = {17: "coco17"}


@dataclass
class KeypointSequence:
    """Per-frame Detections of a keypoint file or folder.

    Attributes:
        frames: Detections in frame order, each with ``index`` = the input's frame number.
        layout: keypoint layout name; fps: frame rate when the file says, else None; source: the path.
    """

    frames: list[Detections]
    layout: str
    source: str
    fps: float | None = None
    meta: dict = field(default_factory=dict)

    def __iter__(self) -> Iterator[Detections]:
        return iter(self.frames)

    def __len__(self) -> int:
        return len(self.frames)


def _triples(values, path: Path, what: str) -> np.ndarray:
    if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        raise ValueError(f"{path}: {what} must be a flat list of numbers (x, y, confidence triples)")
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1 or a.size % 3:
        raise ValueError(f"{path}: {what} must be a flat list of (x, y, confidence) triples, got {a.size} numbers")
    return a.reshape(-1, 3)


def read_openpose(folder: str | Path) -> KeypointSequence:
    """Read an OpenPose ``--write_json`` folder (BODY_25 or COCO-18)."""
    d = Path(folder)
    if not d.is_dir():
        raise ValueError(f"{d}: not a folder of OpenPose *_keypoints.json files")
    files = []
    for p in d.glob("*_keypoints.json"):
        if not p.is_file():  # a FIFO would block the read
            raise ValueError(f"{p}: not a regular file")
        m = re.search(r"(\d+)_keypoints\.json$", p.name)
        if m is None:
            raise ValueError(f"{p}: no frame number before '_keypoints.json' in the file name")
        if int(m.group(1)) > MAX_FRAME:
            raise ValueError(f"{p}: frame number {m.group(1)[:30]} is beyond {MAX_FRAME}")
        files.append((int(m.group(1)), p))
    if not files:
        raise ValueError(f"{d}: holds no *_keypoints.json files")
    files.sort()
    frames, layout, K = [], None, None
    for index, p in files:
        doc = load_json(p, "keypoint file")
        people = doc.get("people") if isinstance(doc, dict) else None
        if not isinstance(people, list):
            raise ValueError(f"{p}: expected an object with a 'people' list")
        kps = []
        for i, person in enumerate(people):
            if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
                raise ValueError(f"{p}: person {i} has no 'pose_keypoints_2d'")
            t = _triples(person["pose_keypoints_2d"], p, f"person {i} pose_keypoints_2d")
            if t.shape[0] == 0:
                continue
            if K is None:
                if t.shape[0] not in OPENPOSE_LAYOUTS:
                    raise ValueError(
                        f"{p}: person {i} has {t.shape[0]} keypoints; OpenPose BODY_25 has 25 and COCO-18 has 18"
                    )
                K, layout = t.shape[0], OPENPOSE_LAYOUTS[t.shape[0]]
            if t.shape[0] != K:
                raise ValueError(f"{p}: person {i} has {t.shape[0]} keypoints, earlier frames have {K}")
            kps.append(t)
        frames.append((index, kps))
    if K is None:
        K, layout = 25, "body25"  # no person anywhere: any layout serves
    out = []
    for index, kps in frames:
        if kps:
            a = np.stack(kps)
            # OpenPose writes (0, 0, 0) for a missing keypoint.
            out.append(Detections(a[..., :2], a[..., 2], layout, index=index))
        else:
            out.append(Detections.empty(K, layout, index=index))
    return KeypointSequence(out, layout, str(d))


def read_coco_results(path: str | Path) -> KeypointSequence:
    """Read a COCO keypoint results file (17 keypoints); frames are the image ids (integers) or their order."""
    p = Path(path)
    doc = load_json(p, "keypoint file")
    if isinstance(doc, dict) and "annotations" in doc:
        doc = doc["annotations"]
    if not isinstance(doc, list):
        raise ValueError(f"{p}: expected a COCO results list of {{'image_id', 'keypoints', 'score'}}")
    by_image: dict = {}
    for i, r in enumerate(doc):
        if not isinstance(r, dict) or "image_id" not in r or "keypoints" not in r:
            raise ValueError(f"{p}: entry {i} lacks 'image_id' or 'keypoints'")
        t = _triples(r["keypoints"], p, f"entry {i} keypoints")
        if t.shape[0] != 17:
            raise ValueError(f"{p}: entry {i} has {t.shape[0]} keypoints; COCO person keypoints have 17")
        image_id, score = r["image_id"], r.get("score")
        if isinstance(image_id, bool) or not isinstance(image_id, (int, str)):
            raise ValueError(f"{p}: entry {i} 'image_id' must be an integer or a string, got {image_id!r:.40}")
        if isinstance(image_id, int) and not 0 <= image_id <= MAX_FRAME:
            raise ValueError(f"{p}: entry {i} 'image_id' {image_id:.3g} is out of range (0 to {MAX_FRAME})")
        if score is not None and (isinstance(score, bool) or not isinstance(score, (int, float))):
            raise ValueError(f"{p}: entry {i} 'score' must be a number, got {score!r:.40}")
        by_image.setdefault(image_id, []).append((t, np.nan if score is None else float(score)))
    ids = sorted(by_image, key=lambda k: (not isinstance(k, int), str(k) if isinstance(k, str) else k))
    numeric = all(isinstance(k, int) and k >= 0 for k in ids)
    out = []
    for n, image_id in enumerate(ids):
        rows = by_image[image_id]
        a = np.stack([t for t, _ in rows])
        score = np.nan_to_num(np.array([s for _, s in rows]), nan=np.nan, posinf=1.0, neginf=0.0)
        # COCO visibility flags (0/1/2) in ground truth, confidences in results: both map to [0, 1].
        conf = a[..., 2] / 2.0 if np.all(np.isin(a[..., 2], (0.0, 1.0, 2.0))) and a[..., 2].max() > 1 else a[..., 2]
        out.append(
            Detections(
                a[..., :2],
                np.clip(conf, 0, 1),
                "coco17",
                score=None if np.any(np.isnan(score)) else np.clip(score, 0, 1),
                index=int(image_id) if numeric else n,
            )
        )
    return KeypointSequence(out, "coco17", str(p), meta={"image_ids": ids})


def write_npz(path: str | Path, frames: list[Detections], *, fps: float | None = None) -> Path:
    """Write Detections to the wtrack NPZ format (all frames in one file); a turning camera's per-frame
    :attr:`Detections.rotation` travels along (``camera_rotation`` [F, 3, 3]) when every frame has one."""
    if not frames:
        raise ValueError("write_npz: no frames")
    layout = frames[0].layout
    K = frames[0].keypoints.shape[1]
    idx, kps, conf = [], [], []
    for n, d in enumerate(frames):
        f = d.index if d.index is not None else n
        idx += [f] * len(d)
        kps.append(d.keypoints.reshape(-1, K, 2))
        conf.append(d.confidence.reshape(-1, K))
    indices = np.array([d.index if d.index is not None else n for n, d in enumerate(frames)], dtype=np.int64)
    p = Path(path)
    with np.errstate(over="ignore"):  # coordinates beyond float32 become ±inf: missing, as on reading
        keypoints = np.concatenate(kps).astype(np.float32)
    extra = {}
    if all(d.rotation is not None for d in frames):
        extra["camera_rotation"] = np.stack([d.rotation for d in frames])
    np.savez_compressed(
        p,
        **extra,
        frames=np.array(idx, dtype=np.int64),
        keypoints=keypoints,
        confidence=np.concatenate(conf).astype(np.float32),
        frame_indices=indices,
        layout=np.array(layout),
        fps=np.array(np.nan if fps is None else fps),
    )
    return p


def read_npz(path: str | Path) -> KeypointSequence:
    """Read the wtrack NPZ format (see :func:`write_npz`); any damage is a ValueError naming the file."""
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # truncated or corrupt archives raise zipfile, zlib, EOF and pickle errors
        raise ValueError(f"{p}: not a readable NPZ file ({type(e).__name__}: {str(e)[:80]})") from None
    need = {"frames", "keypoints", "confidence", "layout"}
    if not need <= set(arrays):
        raise ValueError(f"{p}: NPZ lacks {', '.join(sorted(need - set(arrays)))}")
    f, kp, conf = arrays["frames"], arrays["keypoints"], arrays["confidence"]
    if f.dtype.kind not in "iu" or kp.dtype.kind not in "fiu" or conf.dtype.kind not in "fiu":
        raise ValueError(f"{p}: frames must be integers and keypoints/confidence numbers, got {f.dtype}, "
                         f"{kp.dtype}, {conf.dtype}")  # fmt: skip
    if kp.ndim != 3 or kp.shape[2] != 2 or conf.shape != kp.shape[:2] or f.shape != kp.shape[:1]:
        raise ValueError(f"{p}: expected frames [M], keypoints [M, K, 2], confidence [M, K]; got {f.shape}, "
                         f"{kp.shape}, {conf.shape}")  # fmt: skip
    layout = arrays["layout"]
    if layout.dtype.kind not in "US" or layout.ndim != 0 or not str(layout):
        raise ValueError(f"{p}: 'layout' must be a layout name (a string)")
    layout = str(layout)
    indices = arrays.get("frame_indices", np.unique(f))
    if indices.dtype.kind not in "iu" or indices.ndim != 1 or len(np.unique(indices)) != len(indices):
        raise ValueError(f"{p}: 'frame_indices' must be distinct integers, one per frame")
    if not np.isin(f, indices).all():
        raise ValueError(f"{p}: 'frames' names frame {int(f[~np.isin(f, indices)][0])}, not in 'frame_indices'")
    if len(indices) and (indices.min() < 0 or indices.max() > MAX_FRAME):
        raise ValueError(f"{p}: frame numbers must be 0 to {MAX_FRAME}, got {int(indices.min())}..{int(indices.max())}")
    fps = None
    if "fps" in arrays:
        v = arrays["fps"]
        if v.dtype.kind not in "fiu" or v.size != 1:
            raise ValueError(f"{p}: 'fps' must be a number")
        fps = float(v.reshape(-1)[0]) if np.isfinite(v).all() and float(v.reshape(-1)[0]) > 0 else None
    rotation = arrays.get("camera_rotation")
    if rotation is not None:
        r = np.asarray(rotation, dtype=np.float64) if rotation.dtype.kind in "fiu" else None
        ok = r is not None and r.shape == (len(indices), 3, 3) and np.isfinite(r).all()
        ok = ok and np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3), atol=1e-4) and (np.linalg.det(r) > 0).all()
        if not ok:
            raise ValueError(f"{p}: 'camera_rotation' must hold one 3x3 rotation matrix per frame")
        # float32 on disk: the nearest rotations, so that the Detections' own check (1e-6) holds
        rotation = Rotation.from_matrix(r).as_matrix()
    out = []
    for n, i in enumerate(indices):
        m = f == i
        out.append(Detections(kp[m].astype(np.float64), conf[m].astype(np.float64), layout, index=int(i),
                              rotation=None if rotation is None else rotation[n]))  # fmt: skip
    return KeypointSequence(out, layout, str(p), fps=fps)


def open_keypoints(path: str | Path) -> KeypointSequence:
    """Read any supported keypoint input: an OpenPose folder, a COCO results .json, or a wtrack .npz."""
    p = Path(path)
    if not p.exists():
        raise ValueError(f"{p}: no such file or folder")
    if not (p.is_dir() or p.is_file()):  # a FIFO or a device would block or never end
        raise ValueError(f"{p}: not a regular file or folder")
    if p.is_dir():
        return read_openpose(p)
    if p.suffix.lower() == ".npz":
        return read_npz(p)
    if p.suffix.lower() == ".json":
        if p.name.endswith("_keypoints.json"):
            raise ValueError(f"{p}: an OpenPose frame file; pass its folder instead")
        return read_coco_results(p)
    raise ValueError(f"{p}: unknown keypoint input (an OpenPose folder, a COCO results .json or a wtrack .npz)")
