"""Deterministic mutations of valid inputs for the fuzz test: structured (JSON values replaced, keys removed) and
byte-level (truncation, bit flips)."""

from __future__ import annotations

import copy
import json
import math
import random

import numpy as np

BAD_VALUES = [None, "x", "", [], {}, -1, 0, 1, 1e308, -1e308, 10**30, True, [[[[[]]]]], "NaN", [1, 2], {"a": 1}]


def _paths(doc, prefix=()):
    """Every (path, value) in a JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:6]):  # the first few entries of long lists are enough
            yield from _paths(v, prefix + (i,))


def _set(doc, path, value, delete=False):
    node = doc
    for k in path[:-1]:
        node = node[k]
    if delete and isinstance(node, dict):
        del node[path[-1]]
    elif delete and isinstance(node, list):
        node.pop(path[-1])
    else:
        node[path[-1]] = value


def json_mutants(doc, count: int, seed: int) -> list[str]:
    """``count`` mutated texts of a JSON document."""
    rng = random.Random(seed)
    text = json.dumps(doc)
    paths = [p for p, _ in _paths(doc) if p]
    out = []
    for i in range(count):
        kind = i % 6
        if kind == 4:  # truncated
            out.append(text[: rng.randrange(len(text))])
            continue
        if kind == 5:  # a flipped character
            pos = rng.randrange(len(text))
            out.append(text[:pos] + rng.choice('{}[],:"0-9eE.x \\') + text[pos + 1 :])
            continue
        m = copy.deepcopy(doc)
        path = rng.choice(paths)
        if kind == 3:
            _set(m, path, None, delete=True)
        else:
            _set(m, path, rng.choice(BAD_VALUES))
        t = json.dumps(m)
        if kind == 2:  # non-standard constants many writers emit
            t = t.replace("1e+308", rng.choice(["Infinity", "-Infinity", "NaN"]))
        out.append(t)
    return out


def npz_mutants(arrays: dict, count: int, seed: int) -> list[dict | bytes]:
    """``count`` mutations of an NPZ's arrays (dicts to save) or raw broken bytes."""
    rng = np.random.default_rng(seed)
    keys = list(arrays)
    out = []
    for i in range(count):
        m = {k: np.array(v, copy=True) for k, v in arrays.items()}
        kind = i % 7
        k = keys[i % len(keys)]
        if kind == 0:
            del m[k]
        elif kind == 1:
            m[k] = np.array(["x"] * max(m[k].size, 1))
        elif kind == 2:
            m[k] = m[k].reshape(-1)[: max(m[k].size // 2, 0)]
        elif kind == 3 and m[k].dtype.kind == "f":
            m[k] = np.where(rng.random(m[k].shape) < 0.3, rng.choice([np.nan, np.inf, -np.inf, 1e30]), m[k])
        elif kind == 4 and m[k].dtype.kind in "iu":
            m[k] = m[k] + rng.integers(-(2**40), 2**40, m[k].shape)
        elif kind == 5:
            m[k] = np.zeros((0,) + m[k].shape[1:], m[k].dtype)
        else:
            out.append(b"PK\x03\x04" + bytes(rng.integers(0, 256, 64, dtype=np.uint8)))
            continue
        out.append(m)
    return out


# ---- oracles: whether a document is valid by the documented contract (docs/FORMATS.md), written independently of
# the readers. None: the contract leaves it open (not scored).
MAX_FRAME = 2**31 - 1


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v) -> bool:
    return _number(v) and math.isfinite(v)


def camera_valid(doc) -> bool:
    """camera.json: fx, fy (1 to 1e7 px), cx, cy (within 1e5 px) finite numbers; width, height positive integers up to
    1e5 or absent/null; dist absent/null or 4, 5, 8, 12, 14 finite numbers; R (a rotation) and t (3 finite numbers)
    together or neither; other keys ignored."""
    if not isinstance(doc, dict):
        return False
    if not all(k in doc and _finite(doc[k]) for k in ("fx", "fy", "cx", "cy")):
        return False
    if not all(1.0 <= doc[k] <= 1e7 for k in ("fx", "fy")) or max(abs(doc["cx"]), abs(doc["cy"])) > 1e5:
        return False
    for k in ("width", "height"):
        v = doc.get(k)
        if v is not None and not (_finite(v) and float(v).is_integer() and 0 < v <= 1e5):
            return False
    dist = doc.get("dist")
    if dist is not None and not (isinstance(dist, list) and len(dist) in (4, 5, 8, 12, 14)
                                 and all(_finite(x) for x in dist)):  # fmt: skip
        return False
    R, t = doc.get("R"), doc.get("t")
    if (R is None) != (t is None):
        return False
    if R is not None:
        if not (isinstance(R, list) and len(R) == 3 and all(isinstance(r, list) and len(r) == 3 and
                                                             all(_finite(x) for x in r) for r in R)):  # fmt: skip
            return False
        m = np.array(R, dtype=np.float64)
        if np.abs(m @ m.T - np.eye(3)).max() > 1e-3 or abs(np.linalg.det(m) - 1) > 1e-3:
            return False
        if not (isinstance(t, list) and len(t) == 3 and all(_finite(x) for x in t)):
            return False
    return True


def _keypoint_list(v, count: int | None) -> bool:
    """A flat list of numbers (NaN and ±inf allowed: a missing keypoint) in (x, y, c) triples, ``count`` of them."""
    return (isinstance(v, list) and all(_number(x) for x in v) and len(v) % 3 == 0
            and (count is None or len(v) // 3 == count))  # fmt: skip


def coco_valid(doc) -> bool | None:
    """COCO results: a list (or {"annotations": list}) of objects with image_id (an integer 0..2³¹−1 or a string)
    and keypoints (17 triples); score absent, null or a number; other keys ignored."""
    if isinstance(doc, dict) and "annotations" in doc:
        doc = doc["annotations"]
    if not isinstance(doc, list):
        return False
    if not doc:
        return None  # no detections at all: an empty run either way
    for r in doc:
        if not isinstance(r, dict) or "image_id" not in r or "keypoints" not in r:
            return False
        i = r["image_id"]
        if isinstance(i, bool) or not isinstance(i, (int, str)) or (isinstance(i, int) and not 0 <= i <= MAX_FRAME):
            return False
        if not _keypoint_list(r["keypoints"], 17):
            return False
        if r.get("score") is not None and not _number(r["score"]):
            return False
    return True


def openpose_valid(doc, count: int = 25) -> bool:
    """One OpenPose frame file: an object with a "people" list of objects with "pose_keypoints_2d" (``count``
    triples, or none: an empty detection); other keys (version, person_id, face/hand keypoints) ignored."""
    if not isinstance(doc, dict) or not isinstance(doc.get("people"), list):
        return False
    for person in doc["people"]:
        if not isinstance(person, dict) or "pose_keypoints_2d" not in person:
            return False
        v = person["pose_keypoints_2d"]
        if not (_keypoint_list(v, None) and len(v) // 3 in (0, count)):
            return False
    return True


def parsed(text: str):
    """The document of a JSON text, or a marker that it does not parse."""
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return NOT_JSON


NOT_JSON = object()


LAYOUT_SIZES = {"coco17": 17, "coco18": 18, "body25": 25, "halpe26": 26}


def npz_valid(arrays) -> bool:
    """wtrack NPZ: frames [M] integers, keypoints [M, K, 2] and confidence [M, K] numbers (NaN: missing), layout a
    layout name with K keypoints; frame_indices (optional) distinct integers 0..2³¹−1 holding every frame; fps
    (optional) one number (not finite or ≤ 0: unknown)."""
    if isinstance(arrays, bytes) or not {"frames", "keypoints", "confidence", "layout"} <= set(arrays):
        return False
    f, kp, c, lay = (np.asarray(arrays[k]) for k in ("frames", "keypoints", "confidence", "layout"))
    if f.dtype.kind not in "iu" or kp.dtype.kind not in "iuf" or c.dtype.kind not in "iuf":
        return False
    if kp.ndim != 3 or kp.shape[2] != 2 or c.shape != kp.shape[:2] or f.shape != kp.shape[:1]:
        return False
    if lay.dtype.kind not in "US" or lay.ndim != 0 or LAYOUT_SIZES.get(str(lay)) != kp.shape[1]:
        return False
    fi = np.asarray(arrays.get("frame_indices", np.unique(f)))
    if fi.dtype.kind not in "iu" or fi.ndim != 1 or len(np.unique(fi)) != len(fi) or not np.isin(f, fi).all():
        return False
    if len(fi) and (fi.min() < 0 or fi.max() > MAX_FRAME):
        return False
    if "fps" in arrays:
        v = np.asarray(arrays["fps"])
        if v.dtype.kind not in "iuf" or v.size != 1:
            return False
    return True
