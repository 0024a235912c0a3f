"""Live viewer: the viewer page on ``http://HOST:PORT/`` with poses pushed over a WebSocket (``/stream``) as they are
tracked.

Messages (JSON text frames):

- ``{"type": "hello", "scene": {...}}`` on connecting: the viewer's scene (:func:`wtrack.viewer.scene_from_result`)
  without tracks — fps, joint names and parents, the camera's frustum, the floor;
- ``{"type": "frame", "index": n, "t_read": s, "t_sent": s, "dropped": k, "persons": [{"id", "colour", "height",
  "lost": 0|1, "joints": [J·3 world m]}]}`` per tracked frame; ``t_read`` is when the frame was read (Unix seconds,
  before detection), ``t_sent`` when the message left, so a page on the same machine shows the latency.
- ``{"type": "camera", "scene": {...}}`` when the camera's estimate (self-calibration) changes the world.

Tracking never waits for a client: frames go to a small buffer the server's thread empties; when it is full, or a
client's connection has not taken the previous messages, frames are dropped for it (counted in ``dropped``).
"""

from __future__ import annotations

import asyncio
import collections
import http
import json
import threading
import time

import numpy as np

from ..record import stage_transform
from ..types import PersonState
from ..viewer import bind_error, page_html, scene_geometry, track_colour

WRITE_LIMIT = 1 << 20
"""Bytes a client may have waiting to be sent before further frames skip it."""


class LiveServer:
    """Serves the live viewer and streams frames to every connected page.

    Args:
        skeleton: the tracker's skeleton (joint names and parents for the page).
        camera: the tracker's camera (its world frame places the floor and the frustum).
        fps: the input's frame rate.
        host, port: where to listen (port 0 picks a free one; :attr:`url` says which).
    Raises:
        ValueError: the port cannot be bound (in use, not permitted), or the ``live`` extra is missing.
    """

    def __init__(self, skeleton, camera, fps: float, *, host: str = "127.0.0.1", port: int = 8765,
                 title: str = "wtrack live") -> None:  # fmt: skip
        try:
            from websockets.asyncio.server import broadcast, serve
        except ImportError:
            raise ValueError("--serve needs the websockets package: pip install 'wtrack[live]'") from None
        self._serve, self._send_all = serve, broadcast
        self.skeleton, self.fps, self.title = skeleton, float(fps), title
        self.camera = camera
        self.scene = self._scene(camera, np.zeros((0, 3)))
        self.html = page_html(None).encode()
        self.sent = 0
        self.dropped = 0
        """Frames not delivered: to a slow client, or overwritten in the buffer before the server thread ran."""
        self.latency_ms: collections.deque = collections.deque(maxlen=1000)
        """Per frame: read → sent to the last client [ms]."""
        self._pending: collections.deque = collections.deque(maxlen=32)  # 1 s at 30 fps
        self._clients: set = set()
        self._loop = asyncio.new_event_loop()
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Future | None = None
        self._wake_queued = False  # a wake-up is on its way to the loop (frames queued meanwhile ride along)
        self.host, self.port = host, port
        self._thread = threading.Thread(target=self._run, name="wtrack-live", daemon=True)
        self._thread.start()
        self._started.wait(timeout=10)
        if self._error is not None:
            err = self._error
            raise (bind_error(host, port, err, "--serve") if isinstance(err, OSError) else err)

    label, unit = "live viewer", "messages"
    """How the end-of-run summary names this output and what ``sent`` counts."""

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def _scene(self, camera, points: np.ndarray) -> dict:
        s = {"title": self.title, "fps": self.fps, "joint_names": list(self.skeleton.joint_names),
             "joint_parents": [int(p) for p in self.skeleton.joint_parent], "frames": [], "tracks": []}  # fmt: skip
        s.update(scene_geometry(camera, points))
        return s

    # ---- the tracking side ------------------------------------------------------------------------------------
    def message(self, frame_index: int, states: list[PersonState], camera, t_read: float | None = None) -> dict:
        """The ``frame`` message of one frame (a ``scene`` entry added when the camera changed)."""
        A, b = stage_transform(camera)
        persons = []
        for s in states:
            joints = s.joints_world if s.joints_world is not None else s.joints_cam @ A.T + b
            persons.append({"id": int(s.id), "colour": track_colour(s.id), "height": round(float(s.height), 3),
                            "lost": int(s.status.value == "lost"),
                            "joints": np.round(joints.reshape(-1), 4).tolist()})  # fmt: skip
        item = {"type": "frame", "index": int(frame_index), "t_read": t_read if t_read is not None else time.time(),
                "persons": persons}  # fmt: skip
        if camera is not self.camera:  # the self-calibration moved the world: new floor and frustum
            self.camera = camera
            pts = np.concatenate([np.asarray(p["joints"]).reshape(-1, 3) for p in persons]) if persons else None
            self.scene = self._scene(camera, pts if pts is not None else np.zeros((0, 3)))
            item["scene"] = self.scene
        return item

    def send(self, frame_index: int, states: list[PersonState], camera, t_read: float | None = None) -> None:
        """Queue one frame for the pages (never blocks; does nothing once the server is closed)."""
        if self._loop.is_closed():
            return
        item = self.message(frame_index, states, camera, t_read)
        if len(self._pending) == self._pending.maxlen:
            self.dropped += 1
        self._pending.append(item)
        if self._wake_queued:  # the loop has not run the last wake-up yet: it will send this frame too
            return
        self._wake_queued = True
        try:
            self._loop.call_soon_threadsafe(self._wake_up)
        except RuntimeError:  # closed in between
            pass

    def close(self, timeout: float = 3.0) -> None:
        """Send what is buffered, close the connections and stop the server."""
        if self._thread.is_alive() and self._stop is not None:
            self._loop.call_soon_threadsafe(lambda: self._stop.done() or self._stop.set_result(None))
        self._thread.join(timeout=timeout)

    # ---- the server's thread ----------------------------------------------------------------------------------
    def _wake_up(self) -> None:
        self._wake_queued = False
        # Called in the server's loop for each frame queued: sending there and then (the frames are written to the
        # connections' transports, no task per frame) costs a fraction of waking a waiting task through an Event.
        if self._stop is not None and not self._stop.done():
            self._flush()

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._main())
        except BaseException as e:  # noqa: BLE001 (reported to the constructor's caller)
            self._error = e
            self._started.set()
        finally:
            self._loop.close()

    async def _main(self) -> None:
        self._stop = self._loop.create_future()
        server = await self._serve(
            self._client,
            self.host,
            self.port,
            process_request=self._http,
            ping_interval=5,
            ping_timeout=10,
            write_limit=WRITE_LIMIT,
            compression=None,
        )  # fmt: skip  (local links: deflate would only cost CPU)
        self.port = server.sockets[0].getsockname()[1]
        self._started.set()
        async with server:
            await self._stop
            self._flush()
            for c in list(self._clients):
                await c.close()

    def _flush(self) -> None:
        while self._pending:
            item = self._pending.popleft()
            if "scene" in item:
                self._broadcast(json.dumps({"type": "camera", "scene": item.pop("scene")}))
            item["t_sent"] = time.time()
            item["dropped"] = self.dropped
            self._broadcast(json.dumps(item, separators=(",", ":")))
            if self._clients:
                self.latency_ms.append((time.time() - item["t_read"]) * 1e3)

    def _broadcast(self, text: str) -> None:
        ready = []
        for c in list(self._clients):
            transport = c.transport
            if transport is None or transport.is_closing():
                continue
            if transport.get_write_buffer_size() > WRITE_LIMIT:
                self.dropped += 1  # this client has not taken the previous frames: skip it this time
                continue
            ready.append(c)
        if ready:
            # websockets' broadcast writes the frame to every connection at once, with no task per client; the
            # buffer check above is the back-pressure it leaves to the caller.
            self._send_all(ready, text)
            self.sent += len(ready)

    async def _client(self, connection) -> None:
        self._clients.add(connection)
        try:
            await connection.send(json.dumps({"type": "hello", "scene": self.scene}))
            await connection.wait_closed()
        finally:
            self._clients.discard(connection)

    def _http(self, connection, request):
        path = request.path.split("?", 1)[0]
        if path == "/stream":
            return None  # the WebSocket handshake
        if path in ("/", "/index.html"):
            response = connection.respond(http.HTTPStatus.OK, "")
            response.body = self.html
            for k, v in (("Content-Type", "text/html; charset=utf-8"), ("Content-Length", str(len(self.html)))):
                del response.headers[k]  # respond() made a plain-text response
                response.headers[k] = v
            return response
        return connection.respond(http.HTTPStatus.NOT_FOUND, "not found\n")
