"""Compatible 2D pose models: where they come from, their licences, and a checked download into a cache.

wtrack never bundles model weights; it loads any compatible ONNX model from a path the user gives.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

MODELS_TEXT = """\
Compatible ONNX pose models (COCO-17 keypoints). wtrack bundles none; pass one with --model PATH.

  YOLO-pose (Ultralytics YOLOv8-pose / YOLO11-pose)        output [1, 56, N]
    weights: AGPL-3.0 (Ultralytics); commercial use needs their enterprise licence.
    export:  pip install ultralytics && yolo export model=yolo11n-pose.pt format=onnx imgsz=640
    speed:   yolo11n-pose, fp32, ~65-100 ms per 1280x720 frame on 2 CPU cores.

  RTMO (OpenMMLab MMPose, one-stage multi-person)            outputs dets [1, N, 5], keypoints [1, N, 17, 3]
    code and weights: Apache-2.0.
    export:  MMPose's deployment tools (or the ONNX files the rtmlib project distributes).

Keypoints from other detectors are read directly (wtrack track --keypoints PATH): OpenPose JSON folders
(BODY_25 / COCO-18; OpenPose itself is licensed for non-commercial research), COCO results JSON, wtrack NPZ.

Download a model into the cache (checked against its SHA-256):
  wtrack models download URL --sha256 HEX [--name FILE]
"""


def cache_dir() -> Path:
    """``$WTRACK_CACHE/models`` or ``~/.cache/wtrack/models``."""
    root = os.environ.get("WTRACK_CACHE")
    return (Path(root) if root else Path.home() / ".cache" / "wtrack") / "models"


def download(url: str, sha256: str, *, name: str | None = None, directory: Path | None = None) -> Path:
    """Fetch ``url`` (http, https or file) into the cache, verify its SHA-256, and return the cached path.

    A file already cached with the right checksum is not fetched again. A wrong checksum leaves nothing behind.
    """
    expected = sha256.strip().lower()
    if len(expected) != 64 or any(c not in "0123456789abcdef" for c in expected):
        raise ValueError(f"--sha256 must be 64 hexadecimal digits, got {sha256!r}")
    parsed = urllib.parse.urlparse(url)
    if parsed.scheme not in ("http", "https", "file"):
        raise ValueError(f"{url}: only http(s) and file URLs can be downloaded")
    fname = name or Path(urllib.parse.unquote(parsed.path)).name
    if not fname or "/" in fname or fname in (".", ".."):
        raise ValueError(f"{url}: cannot tell a file name; give --name")
    d = directory or cache_dir()
    d.mkdir(parents=True, exist_ok=True)
    target = d / fname
    if target.is_file() and _sha256(target) == expected:
        return target
    fd, tmp = tempfile.mkstemp(prefix=f".{fname}.", dir=d)
    try:
        with os.fdopen(fd, "wb") as out, urllib.request.urlopen(url, timeout=60) as src:
            shutil.copyfileobj(src, out, length=1 << 20)
        got = _sha256(Path(tmp))
        if got != expected:
            raise ValueError(f"{url}: SHA-256 mismatch (expected {expected}, got {got}); nothing kept")
        os.replace(tmp, target)
    except urllib.error.URLError as e:
        raise ValueError(f"{url}: download failed ({e.reason})") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def _sha256(p: Path) -> str:
    h = hashlib.sha256()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
