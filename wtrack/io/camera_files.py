"""Camera files: wtrack's camera.json, and OpenCV calibration YAML/XML (camera_matrix, distortion_coefficients)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..camera import Camera


def load_camera(path: str | Path) -> Camera:
    """Read a camera.json, or an OpenCV FileStorage calibration (.yml, .yaml, .xml)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such camera file")
    if p.suffix.lower() in (".yml", ".yaml", ".xml"):
        return _load_opencv(p)
    return Camera.load(p)


def _load_opencv(p: Path) -> Camera:
    try:
        return _read_opencv(p)
    except ValueError:
        raise
    except Exception as e:  # OpenCV's parser raises cv2.error and SystemError on malformed files
        raise ValueError(f"{p}: not a readable OpenCV calibration file ({type(e).__name__})") from None


def _scalar(node, p: Path, name: str) -> float | None:
    """A number node's value, None when the node is absent; ValueError for anything else (a string, a list)."""
    if node.empty() or node.isNone():
        return None
    if node.isInt() or node.isReal():
        return node.real()
    raise ValueError(f"{p}: '{name}' must be a number")


def _read_opencv(p: Path) -> Camera:
    fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise ValueError(f"{p}: not a readable OpenCV calibration file")
    try:
        K = fs.getNode("camera_matrix").mat()
        if K is None:
            K = fs.getNode("K").mat()
        if K is None or K.shape != (3, 3):
            raise ValueError(f"{p}: needs a 3×3 'camera_matrix'")
        dist = fs.getNode("distortion_coefficients").mat()
        if dist is None:
            dist = fs.getNode("D").mat()
        w, h = (_scalar(fs.getNode(name), p, name) for name in ("image_width", "image_height"))
        R = fs.getNode("R").mat()
        t = fs.getNode("t").mat()
        if t is None:
            t = fs.getNode("T").mat()
    finally:
        fs.release()
    if (R is None) != (t is None):
        raise ValueError(f"{p}: give both 'R' and 't' (world→camera) or neither")
    K = np.asarray(K, dtype=np.float64)
    if not np.all(np.isfinite(K)) or np.any(K[[0, 1, 2, 2], [1, 0, 0, 1]] != 0) or K[2, 2] != 1:
        raise ValueError(f"{p}: 'camera_matrix' must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (finite; no skew)")
    doc = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    if w is not None:
        doc["width"] = w  # Camera checks that it is a positive integer
    if h is not None:
        doc["height"] = h
    if dist is not None:
        doc["dist"] = np.asarray(dist, dtype=np.float64).ravel().tolist()
    if R is not None and t is not None:
        doc["R"], doc["t"] = np.asarray(R).tolist(), np.asarray(t, dtype=np.float64).ravel().tolist()
    return Camera.from_dict(doc, str(p))
