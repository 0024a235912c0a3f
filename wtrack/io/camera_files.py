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
        w = fs.getNode("image_width").real() or None
        h = fs.getNode("image_height").real() or None
        R = fs.getNode("R").mat()
        t = fs.getNode("t").mat()
        if t is None:
            t = fs.getNode("T").mat()
    finally:
        fs.release()
    if (R is None) != (t is None):
        raise ValueError(f"{p}: give both 'R' and 't' (world→camera) or neither")
    doc = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2])}
    if w and h:
        doc["width"], doc["height"] = int(w), int(h)
    if dist is not None:
        doc["dist"] = np.asarray(dist, dtype=np.float64).ravel().tolist()
    if R is not None and t is not None:
        doc["R"], doc["t"] = np.asarray(R).tolist(), np.asarray(t, dtype=np.float64).ravel().tolist()
    return Camera.from_dict(doc, str(p))
