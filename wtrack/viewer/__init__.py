"""The 3D web viewer: a self-contained page (three.js bundled, nothing fetched at run time) that shows every tracked
person's skeleton over the floor with the camera's frustum and a timeline.

``wtrack view RESULT.json`` serves it on 127.0.0.1 (or writes it with ``--html out.html``); ``wtrack track --serve``
serves the same page fed live over a WebSocket (:mod:`wtrack.live`).

Scene coordinates: metres, world Z up — the result's ``joints_world`` where the camera has extrinsics, else the
exports' stage world (:func:`wtrack.record.stage_transform`: the camera level at the origin looking along +y).
"""

from __future__ import annotations

import base64
import errno
import http.server
import json
import math
import mimetypes
import os
import threading
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..export.json_io import read_json
from ..export.preview import PALETTE  # the preview's colours, so an id looks the same in both
from ..files import quiet_fd
from ..record import stage_transform

STATIC = Path(__file__).parent / "static"


def track_colour(track_id: int) -> str:
    """The track's colour as ``#rrggbb`` (the preview's colour for the same id)."""
    r, g, b = PALETTE[int(track_id) % len(PALETTE)]
    return f"#{r:02x}{g:02x}{b:02x}"


def scene_geometry(camera: Camera, points: np.ndarray) -> dict:
    """The static parts of a scene around world ``points`` [N, 3] (m): the floor grid, the camera's frustum and
    the point the view looks at."""
    A, b = stage_transform(camera)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        pts = (A @ np.array([0.0, 0.0, 4.0]) + b)[None]  # nobody yet: 4 m in front of the camera
    w = camera.width or 2 * camera.cx
    h = camera.height or 2 * camera.cy
    rays = [A @ np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
            for u, v in ((0, 0), (w, 0), (w, h), (0, h))]  # fmt: skip
    return _layout(pts, b, rays, 0.0 if camera.has_extrinsics else None)


def _layout(pts: np.ndarray, centre: np.ndarray | None, rays, floor_z: float | None) -> dict:
    """Floor grid, frustum and view target around world points ``pts`` [N, 3] (m): ``rays`` are the image corners'
    directions [4][3] at unit depth from the camera ``centre`` (None: no camera); ``floor_z`` None puts the floor
    at the lowest joints."""
    target = np.median(pts, axis=0)
    camera = None
    if centre is not None:
        # The image corners at a depth that reads well beside the people.
        depth = float(np.clip(0.12 * np.linalg.norm(target - centre), 0.25, 1.5))
        camera = {"centre": _r(centre), "corners": [_r(np.asarray(r) * depth + centre) for r in rays]}
    if floor_z is None:
        floor_z = float(np.percentile(pts[:, 2], 2))
    reach = float(np.max(np.linalg.norm(pts[:, :2] - target[:2], axis=1)))
    size = max(4.0, 2.0 * math.ceil(reach + 1.0))
    return {
        "camera": camera,
        "floor": {"z": round(floor_z, 4), "centre": _r(target[:2]), "size": size},
        "target": _r(target),
    }


def scene_from_result(doc: dict, source: str = "result", title: str | None = None) -> dict:
    """The viewer's scene from a ``wtrack.tracks/1`` document.

    Returns a dict with ``fps``, ``joint_names``, ``joint_parents``, ``frames`` (input frame numbers), ``tracks``
    (``id``, ``colour``, ``height`` [m], ``frames``, ``joints`` [F][J·3] world m, ``lost`` [F] 0/1) and the
    geometry of :func:`scene_geometry`. Raises ValueError naming ``source`` when the document is malformed.
    """
    try:
        camera = Camera.from_dict(doc["camera"], f"{source}: camera")
        A, b = stage_transform(camera)
        parents = [int(p) for p in doc["joint_parents"]]
        names = [str(n) for n in doc["joint_names"]]
        fps = float(doc["fps"])
        tracks: dict[int, dict] = {}
        frames = []
        for fr in doc["frames"]:
            index = int(fr["index"])
            frames.append(index)
            for p in fr["persons"]:
                tid = int(p["id"])
                if "joints_world" in p:
                    joints = np.asarray(p["joints_world"], dtype=np.float64)
                else:
                    joints = np.asarray(p["joints_cam"], dtype=np.float64) @ A.T + b
                if joints.shape != (len(parents), 3):
                    raise ValueError(f"frame {index}, id {tid}: joints of shape {joints.shape}, expected "
                                     f"({len(parents)}, 3)")  # fmt: skip
                t = tracks.setdefault(tid, {"id": tid, "colour": track_colour(tid), "height": None, "frames": [],
                                            "joints": [], "lost": []})  # fmt: skip
                t["height"] = float(p["height"]) if p.get("height") is not None else t["height"]
                t["frames"].append(index)
                t["joints"].append(joints)
                t["lost"].append(1 if p.get("status") == "lost" else 0)
    except (KeyError, TypeError, ValueError) as e:
        what = f"missing field {e}" if isinstance(e, KeyError) else str(e)
        raise ValueError(f"{source}: malformed result JSON: {what}") from None
    if not (fps > 0):
        raise ValueError(f"{source}: malformed result JSON: fps must be > 0, got {fps}")
    everything = np.concatenate([np.concatenate(t["joints"]) for t in tracks.values()]) if tracks else np.zeros((0, 3))
    for t in tracks.values():
        t["joints"] = [_r(j.reshape(-1), 4) for j in t["joints"]]
    scene = {
        "title": title or "wtrack",
        "fps": fps,
        "joint_names": names,
        "joint_parents": parents,
        "frames": sorted(set(frames)),
        "tracks": sorted(tracks.values(), key=lambda t: t["id"]),
    }
    scene.update(scene_geometry(camera, everything))
    return scene


def load_scene(path: str | Path) -> dict:
    """The scene of a result JSON file (:func:`scene_from_result`) or of a GLB wtrack wrote (:func:`scene_from_glb`);
    ValueError naming the file on bad input."""
    p = Path(path)
    if p.suffix.lower() == ".glb":
        return scene_from_glb(p)
    if p.suffix.lower() != ".json":
        raise ValueError(f"{p}: the viewer reads wtrack result JSON (.json) or wtrack's GLB (.glb); USD and BVH are "
                         "not read")  # fmt: skip
    return scene_from_result(read_json(p), str(p), title=p.name)


def scene_from_glb(path: str | Path) -> dict:
    """The viewer's scene of a GLB written by ``wtrack track --gltf`` (its joints evaluated node by node)."""
    from ..export.gltf import read_gltf_tracks

    p = Path(path)
    doc = read_gltf_tracks(p)
    tracks, everything = [], []
    for tid in sorted(doc["tracks"]):
        t = doc["tracks"][tid]
        everything.append(t["joints"].reshape(-1, 3))
        tracks.append({"id": tid, "colour": track_colour(tid), "height": t["height"],
                       "frames": t["frames"].tolist(), "joints": [_r(j.reshape(-1), 4) for j in t["joints"]],
                       "lost": [0 if s else 1 for s in t["shown"]]})  # fmt: skip
    pts = np.concatenate(everything) if everything else np.zeros((1, 3))
    floor_z = float(np.percentile(pts[:, 2], 2))
    floor_z = 0.0 if abs(floor_z) < 0.15 else floor_z  # a calibrated world has its floor at z = 0
    cam = doc["camera"]
    rays = None
    if cam is not None:
        ty = math.tan(cam["yfov"] / 2)
        tx = ty * cam["aspect"]
        rays = [cam["rotation"] @ np.array([u * tx, v * ty, 1.0]) for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    scene = {"title": p.name, "fps": doc["fps"], "joint_names": doc["joint_names"],
             "joint_parents": doc["joint_parents"], "frames": sorted({f for t in tracks for f in t["frames"]}),
             "tracks": tracks}  # fmt: skip
    scene.update(_layout(pts, None if cam is None else cam["centre"], rays, floor_z))
    return scene


def page_html(scene: dict | None, *, video: str | None = None) -> str:
    """The viewer page, self-contained: three.js, the viewer and (when given) the scene inlined.

    Args:
        scene: the scene (:func:`scene_from_result`); None for a live page, which connects to ``/stream``.
        video: URL of the source video, shown in a corner and kept in step with the timeline.
    """
    template = (STATIC / "viewer.html").read_text()
    bundle = base64.b64encode((STATIC / "three.bundle.min.js").read_bytes()).decode()
    importmap = json.dumps({"imports": {"three-bundle": f"data:text/javascript;base64,{bundle}"}})
    html = template.replace("<!--IMPORTMAP-->", f'<script type="importmap">{importmap}</script>')
    if video:
        tag = f'<video id="video" src="{_attr(video)}" muted playsinline preload="auto"></video>'
        html = html.replace("<!--VIDEO-->", tag)
    if scene is not None:
        data = json.dumps(scene, separators=(",", ":")).replace("</", "<\\/")
        html = html.replace("<!--SCENE-->", f"<script>window.WTRACK_SCENE = {data};</script>")
    viewer = (STATIC / "viewer.js").read_text().replace("</script", "<\\/script")
    return html.replace("<!--VIEWER-->", f'<script type="module">\n{viewer}</script>')


BROWSER_CODECS = {"avc1", "h264", "x264", "vp08", "vp80", "vp09", "vp90", "av01"}
"""Video codecs (OpenCV FourCC, lower case) that browsers play in MP4 or WebM."""


def browser_video(path: str | Path, out: str | Path | None = None, *, width: int = 640, progress=None) -> Path:
    """The video as a browser can play it: ``path`` itself when it is MP4/WebM in a codec browsers play, else a
    VP8 WebM copy ``width`` px wide written to ``out`` (a temporary file when None).

    Raises:
        ValueError: the video cannot be read or converted (naming the file).
    """
    import cv2

    p = Path(path)
    cap = cv2.VideoCapture(str(p))
    try:
        if not cap.isOpened():
            raise ValueError(f"--video {p}: cannot read this video")
        code = int(cap.get(cv2.CAP_PROP_FOURCC))
        fourcc = "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4)).lower()
        if p.suffix.lower() in (".mp4", ".webm", ".m4v") and fourcc in BROWSER_CODECS:
            return p
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if w <= 0 or h <= 0:
            raise ValueError(f"--video {p}: cannot read this video")
        size = (min(width, w), int(round(h * min(width, w) / w / 2)) * 2)
        if out is None:
            import tempfile

            fd, name = tempfile.mkstemp(prefix="wtrack_view_", suffix=".webm")
            os.close(fd)
            out = name
        with quiet_fd(2):  # OpenCV prints a harmless "tag 'VP80' is not supported ... falling back" for WebM
            writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"VP80"), fps, size)
        if not writer.isOpened():
            raise ValueError(f"--video {p}: this OpenCV cannot write WebM to convert it; give an H.264 MP4")
        try:
            n = 0
            while True:
                ok, frame = cap.read()
                if not ok:
                    break
                writer.write(cv2.resize(frame, size, interpolation=cv2.INTER_AREA))
                n += 1
                if progress is not None:
                    progress(n)
        finally:
            writer.release()
        if n == 0:
            raise ValueError(f"--video {p}: no frames could be read")
        return Path(out)
    finally:
        cap.release()


def _attr(text: str) -> str:
    return text.replace("&", "&amp;").replace('"', "&quot;").replace("<", "&lt;")


def _r(a, nd: int = 4) -> list:
    return np.round(np.asarray(a, dtype=np.float64), nd).tolist()


def bind_error(host: str, port: int, error: OSError, option: str = "--port") -> ValueError:
    """A one-line error for a server that cannot listen."""
    if error.errno == errno.EADDRINUSE:
        return ValueError(f"{option} {port}: port {port} on {host} is in use (another viewer?); choose another")
    return ValueError(f"{option} {port}: cannot listen on {host}:{port}: {error.strerror or error}")


class ViewerServer:
    """Serves a viewer page (and the source video, with HTTP ranges so it can seek) on ``host:port`` from a
    background thread. ``port`` 0 picks a free one; :attr:`url` says where.

    Raises:
        ValueError: the port cannot be bound (in use, not permitted).
    """

    def __init__(self, html: str, *, video: Path | None = None, host: str = "127.0.0.1", port: int = 8000) -> None:
        page = html.encode()
        video_path = Path(video) if video is not None else None

        class Handler(http.server.BaseHTTPRequestHandler):
            def log_message(self, *args) -> None:  # quiet: the CLI prints the URL once
                pass

            def do_GET(self) -> None:  # noqa: N802 (the stdlib's name)
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, page, "text/html; charset=utf-8")
                elif path == "/video" and video_path is not None:
                    self._video()
                else:
                    self._send(404, b"not found\n", "text/plain")

            def _send(self, code: int, body: bytes, kind: str, extra: dict | None = None) -> None:
                self.send_response(code)
                self.send_header("Content-Type", kind)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                for k, v in (extra or {}).items():
                    self.send_header(k, v)
                self.end_headers()
                try:
                    self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def _video(self) -> None:
                size = video_path.stat().st_size
                first, last = 0, size - 1
                rng = self.headers.get("Range", "")
                if rng.startswith("bytes="):
                    a, _, z = rng[6:].split(",")[0].partition("-")
                    try:
                        first = int(a) if a else max(size - int(z), 0)
                        last = min(int(z), size - 1) if (a and z) else size - 1
                    except ValueError:
                        first, last = 0, size - 1
                if first > last:
                    self._send(416, b"", "text/plain", {"Content-Range": f"bytes */{size}"})
                    return
                with open(video_path, "rb") as f:
                    f.seek(first)
                    body = f.read(min(last - first + 1, 8 << 20))
                last = first + len(body) - 1
                code = 206 if rng else 200
                kind = mimetypes.guess_type(video_path.name)[0] or "video/mp4"
                self._send(code, body, kind, {"Accept-Ranges": "bytes",
                                                     "Content-Range": f"bytes {first}-{last}/{size}"})  # fmt: skip

        try:
            self.httpd = http.server.ThreadingHTTPServer((host, port), Handler)
        except OSError as e:
            raise bind_error(host, port, e) from None
        self.httpd.daemon_threads = True
        self.host, self.port = host, self.httpd.server_address[1]
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="wtrack-viewer", daemon=True)
        self.thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)
