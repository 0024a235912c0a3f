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


# ---- OpenCV calibration YAML: structured mutants of a spec, rendered to FileStorage YAML, and their oracle.
BAD_YAML_SCALARS = ["x", -1, 0, 1.5, 1e308, float("nan"), ""]


def yaml_spec(camera) -> dict:
    """The spec of a calibration file: scalars and (rows, cols, data) matrices by node name."""
    c = camera
    spec = {"image_width": int(c.width), "image_height": int(c.height),
            "camera_matrix": [3, 3, [c.fx, 0.0, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0]],
            "distortion_coefficients": [1, 5, [-0.1, 0.01, 0.0, 0.0, 0.0]]}  # fmt: skip
    if c.R is not None:
        spec["R"] = [3, 3, [float(v) for v in np.asarray(c.R).ravel()]]
        spec["t"] = [3, 1, [float(v) for v in np.asarray(c.t).ravel()]]
    return spec


def _yaml_value(v) -> str:
    if isinstance(v, float) and math.isnan(v):
        return ".nan"
    return repr(v) if isinstance(v, float) else str(v)


def yaml_text(spec: dict) -> str:
    out = ["%YAML:1.0", "---"]
    for name, v in spec.items():
        if isinstance(v, list):
            rows, cols, data = v
            out += [f"{name}: !!opencv-matrix", f"   rows: {rows}", f"   cols: {cols}", "   dt: d",
                    "   data: [ " + ", ".join(_yaml_value(x) for x in data) + " ]"]  # fmt: skip
        else:
            out.append(f"{name}: {_yaml_value(v)}")
    return "\n".join(out) + "\n"


def yaml_mutants(spec: dict, count: int, seed: int) -> list[dict]:
    """``count`` structured mutations of a spec: a scalar or matrix entry replaced, a node removed, the shape
    changed, R or t alone, R not a rotation."""
    rng = random.Random(seed)
    out = []
    for i in range(count):
        m = copy.deepcopy(spec)
        kind = i % 6
        name = rng.choice(list(m))
        if kind == 0:
            del m[name]
        elif kind == 1 and not isinstance(m[name], list):
            m[name] = rng.choice(BAD_YAML_SCALARS)
        elif kind in (1, 2) and isinstance(m[name], list):
            data = m[name][2]
            data[rng.randrange(len(data))] = rng.choice(BAD_YAML_SCALARS + [0.0, 2.0, 1e-9])
        elif kind == 3 and isinstance(m[name], list):
            m[name][rng.choice([0, 1])] += rng.choice([-1, 1])
        elif kind == 4:
            m.pop(rng.choice(["R", "t"]), None)
        elif kind == 5 and "R" in m:
            m["R"][2] = [2.0 * v for v in m["R"][2]]
        out.append(m)
    return out


def _matrix(v, shapes) -> list | None:
    """The data of a matrix entry when it is well formed (rows × cols finite numbers, a listed shape)."""
    if not isinstance(v, list):
        return None
    rows, cols, data = v
    if rows * cols != len(data) or (rows, cols) not in shapes:
        return None
    return data if all(_finite(x) for x in data) else None


def yaml_valid(spec: dict) -> bool:
    """OpenCV calibration: camera_matrix a 3×3 [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (fx, fy 1..1e7 px, cx, cy
    within 1e5 px); image_width, image_height each absent or a positive integer up to 1e5 (as in camera.json);
    distortion_coefficients absent or 4, 5, 8, 12, 14 finite numbers (1×n or n×1); R (a rotation, 3×3) and t
    (3×1 or 1×3) together or neither."""
    K = _matrix(spec.get("camera_matrix"), [(3, 3)])
    if K is None or any(K[k] != 0 for k in (1, 3, 6, 7)) or K[8] != 1:
        return False
    doc = {"fx": K[0], "fy": K[4], "cx": K[2], "cy": K[5]}
    for key, name in (("image_width", "width"), ("image_height", "height")):
        if key in spec:
            if not _number(spec[key]):
                return False  # "" and "x" are strings in YAML
            doc[name] = spec[key]
    if "distortion_coefficients" in spec:
        v = spec["distortion_coefficients"]
        n = v[0] * v[1] if isinstance(v, list) else 0
        d = _matrix(v, [(1, n), (n, 1)])
        if d is None:
            return False
        doc["dist"] = d
    if "R" in spec or "t" in spec:
        R, t = _matrix(spec.get("R"), [(3, 3)]), _matrix(spec.get("t"), [(3, 1), (1, 3)])
        if R is None or t is None:
            return False
        doc["R"], doc["t"] = [R[0:3], R[3:6], R[6:9]], t
    return camera_valid(doc)


# ---- skeleton files: structured mutants of the numeric and structural fields docs/SKELETON_FORMAT.md defines,
# with their oracle (the contract: topological joints, one free root first, DOF types, non-negative finite lengths,
# non-zero finite directions, axes a permutation of xyz, one [min <= max] finite or null limit per rotation, sizes
# finite and positive with min <= default <= max).
SKELETON_BAD = [None, "x", True, -1, 0, 0.05, 1e308, float("nan"), float("inf"), [], [0, 0, 0], [1, 0], [10, -10],
                "ball", "hinge", "fixed", "free", "bogus", "xzy", "xxy"]  # fmt: skip
ROTATIONS = {"free": 3, "ball": 3, "hinge": 1, "fixed": 0}


def skeleton_mutants(doc: dict, count: int, seed: int) -> list[dict]:
    """``count`` mutations of one field each: a joint's length, direction, dof, axes, one limit or its parent, or
    the size's default, min or max. The pose prior is left out (it names DOFs a DOF-type change removes)."""
    rng = random.Random(seed)
    base = copy.deepcopy(doc)
    base.pop("pose_prior", None)
    out = []
    for i in range(count):
        m = copy.deepcopy(base)
        field = ["length", "direction", "dof", "axes", "limit", "parent", "size"][i % 7]
        if field == "size":
            m["size"][rng.choice(["default", "min", "max"])] = rng.choice(SKELETON_BAD + [1.2, 2.5, 0.5])
        else:
            j = m["joints"][rng.randrange(len(m["joints"]))]
            if field == "limit":
                lims = j.get("limits_deg")
                if lims:
                    lims[rng.randrange(len(lims))] = rng.choice(SKELETON_BAD + [[-30, 30], None])
            elif field == "parent":
                names = [x["name"] for x in m["joints"]]
                j["parent"] = rng.choice(names + [None, "nobody"])
            else:
                j[field] = rng.choice(SKELETON_BAD)
        out.append(m)
    return [base] + out


def skeleton_valid(doc: dict) -> bool:
    """The contract's verdict on the fields the mutants touch (the rest of the file is the shipped, valid one)."""
    joints = doc["joints"]
    seen = set()
    for i, j in enumerate(joints):
        dof = j.get("dof", "fixed")
        if not isinstance(dof, str) or dof not in ROTATIONS or (i == 0) != (dof == "free"):
            return False
        p = j.get("parent")
        if (i == 0) != (p is None) or (p is not None and (not isinstance(p, str) or p not in seen)):
            return False
        seen.add(j["name"])
        if i > 0:
            length, d = j.get("length"), j.get("direction")
            if not (_finite(length) and length >= 0):
                return False
            if not (isinstance(d, list) and len(d) == 3 and all(_finite(x) for x in d)):
                return False
            if length > 0 and not any(x != 0 for x in d):
                return False
        if dof in ("free", "ball"):
            axes = j.get("axes", "xyz")
            if not (isinstance(axes, str) and sorted(axes) == ["x", "y", "z"]):
                return False
        lims = j.get("limits_deg", [None] * ROTATIONS[dof])
        if not isinstance(lims, list) or len(lims) != ROTATIONS[dof]:
            return False
        for lim in lims:
            if lim is not None and not (isinstance(lim, list) and len(lim) == 2 and all(_finite(x) for x in lim)
                                        and lim[0] <= lim[1]):  # fmt: skip
                return False
    size = doc.get("size", {})
    vals = {k: size[k] for k in ("default", "min", "max") if k in size}
    if not all(_finite(v) and v > 0 for v in vals.values()):
        return False
    d = vals.get("default", 1.0)
    return vals.get("min", 0.05 * d) <= d <= vals.get("max", 10.0 * d)
