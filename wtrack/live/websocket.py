"""Live viewer: the viewer page on ``http://HOST:PORT/`` with poses pushed over a WebSocket (``/stream``) as they are
tracked.

Messages (JSON text frames):

- ``{"type": "hello", "scene": {...}}`` on connecting: the viewer's scene (:func:`wtrack.viewer.scene_from_result`)
  without tracks — fps, joint names and parents, the camera's frustum, the floor;
- ``{"type": "frame", "index": n, "t_read": s, "t_sent": s, "dropped": k, "persons": [{"id", "colour", "height",
  "lost": 0|1, "joints": [J·3 world m]}]}`` per tracked frame; ``t_read`` is when the frame was read (Unix seconds,
  before detection), ``t_sent`` when the message left, so a page on the same machine shows the latency.
- ``{"type": "camera", "scene": {...}}`` when the camera's estimate (self-calibration) changes the world.

Tracking never waits for a client: each frame is encoded and written from the tracking loop itself to every page's
non-blocking socket (websockets' Sans-I/O protocol frames it); what a socket cannot take at once waits in that
connection's buffer, and while the buffer holds more than :data:`WRITE_LIMIT` bytes the page's frames are dropped
(counted in ``dropped``). The server's thread accepts connections, serves the page, answers pings and closes, and
flushes buffers; it is not woken per frame — handing it the interpreter lock each frame cost more than the sending.
"""

from __future__ import annotations

import collections
import http
import json
import selectors
import socket
import threading
import time

import numpy as np

from ..record import stage_transform
from ..types import PersonState
from ..viewer import bind_error, page_html, scene_geometry, track_colour

WRITE_LIMIT = 1 << 20
"""Bytes a client may have waiting to be sent before further frames skip it."""

PING_INTERVAL, PING_TIMEOUT, CLOSE_GRACE = 5.0, 10.0, 2.0
"""Seconds between keep-alive pings, the silence after which a page is taken for gone, and how long a page may
keep its side open after ours closed."""


class _Connection:
    """One client socket with its WebSocket protocol state; ``lock`` serialises writes from the two threads."""

    __slots__ = ("sock", "protocol", "out", "lock", "heard", "pinged", "eof", "events", "shut_at", "scene")

    def __init__(self, sock: socket.socket, protocol) -> None:
        self.sock, self.protocol = sock, protocol
        self.out = b""  # bytes the socket has not taken yet
        self.lock = threading.Lock()
        self.heard = self.pinged = time.monotonic()
        self.eof = False  # the protocol ended its side (after an HTTP response, a close): half-close once flushed
        self.events = selectors.EVENT_READ  # what the server's selector waits for on this socket
        self.shut_at: float | None = None  # when our side was half-closed (the peer gets CLOSE_GRACE to close its own)
        self.scene: dict | None = None  # the scene this page has (a page that skipped a camera change gets it later)

    def write(self) -> bool:
        """Move the protocol's outgoing bytes to the socket without blocking (caller holds ``lock``); what the
        socket does not take stays in ``out``. False when the connection is broken."""
        for data in self.protocol.data_to_send():
            if data:
                self.out += data
            else:  # the protocol's end of stream
                self.eof = True
        if self.out:
            try:
                n = self.sock.send(self.out)
                self.out = self.out[n:]
            except BlockingIOError:
                pass
            except OSError:
                return False
        return True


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
            from websockets.datastructures import Headers
            from websockets.http11 import Request, Response
            from websockets.protocol import State
            from websockets.server import ServerProtocol
        except ImportError:
            raise ValueError("--serve needs the websockets package: pip install 'wtrack[live]'") from None
        self._protocol, self._request, self._response, self._headers = ServerProtocol, Request, Response, Headers
        self._open = State.OPEN
        self.skeleton, self.fps, self.title = skeleton, float(fps), title
        self.camera = camera
        self.scene = self._scene(camera, np.zeros((0, 3)))
        self.html = page_html(None).encode()
        self.sent = 0
        """Messages written to pages (one per page and frame)."""
        self.dropped = 0
        """Frames not delivered to a page whose connection had not taken the previous ones."""
        self.latency_ms: collections.deque = collections.deque(maxlen=1000)
        """Per frame: read → sent to the last page [ms]."""
        self._clients: tuple[_Connection, ...] = ()  # open WebSocket connections (replaced whole, never mutated)
        self._closed = False
        try:
            self._listener = socket.create_server((host, port), family=_family(host), backlog=16)
        except OSError as e:
            raise bind_error(host, port, e, "--serve") from None
        self._listener.setblocking(False)
        self.host, self.port = host, self._listener.getsockname()[1]
        self._wake_r, self._wake_w = socket.socketpair()  # close() interrupts the server's select with it
        self._thread = threading.Thread(target=self._run, name="wtrack-live", daemon=True)
        self._thread.start()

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
        """Write one frame to every connected page (never blocks; does nothing once the server is closed)."""
        if self._closed:
            return
        clients = self._clients
        if not clients:
            if camera is not self.camera:  # keep the scene a page gets on connecting current
                self.message(frame_index, states, camera, t_read)
            return
        item = self.message(frame_index, states, camera, t_read)
        item.pop("scene", None)
        scene, camera_text = self.scene, None
        item["t_sent"] = time.time()
        item["dropped"] = self.dropped
        text = json.dumps(item, separators=(",", ":")).encode()
        delivered = False
        for c in clients:
            with c.lock:
                if len(c.out) > WRITE_LIMIT:
                    self.dropped += 1  # this page has not taken the previous frames: skip it this time
                    continue
                if c.protocol.state is not self._open:  # closing: the server's thread removes it
                    continue
                if c.scene is not scene:  # the world moved since this page's last message: the new floor first
                    if camera_text is None:
                        camera_text = json.dumps({"type": "camera", "scene": scene}).encode()
                    c.protocol.send_text(camera_text)
                    c.scene = scene
                c.protocol.send_text(text)
                if c.write():
                    self.sent += 1
                    delivered = True
        if delivered:
            self.latency_ms.append((time.time() - item["t_read"]) * 1e3)

    def close(self, timeout: float = 3.0) -> None:
        """Send what is buffered, close the connections and stop the server."""
        self._closed = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass
        self._thread.join(timeout=timeout)

    # ---- the server's thread ----------------------------------------------------------------------------------
    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self._listener, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        conns: dict[socket.socket, _Connection] = {}
        try:
            while not self._closed:
                for key, _ in sel.select(timeout=min(1.0, PING_INTERVAL)):
                    if key.fileobj is self._listener:
                        self._accept(sel, conns)
                    elif key.fileobj is not self._wake_r:  # readable or writable: read what came, flush
                        self._receive(sel, conns, conns[key.fileobj])
                now = time.monotonic()
                for c in list(conns.values()):
                    with c.lock:
                        if c.protocol.state is self._open and now - c.pinged > PING_INTERVAL:
                            if now - c.heard > PING_TIMEOUT:
                                c.protocol.fail(1011, "keepalive ping timeout")
                            else:
                                c.protocol.send_ping(b"")
                            c.pinged = now
                        ok = c.write()
                        done = c.eof and not c.out
                        # Wait for writability only while bytes are left over (the page's 0.8 MB, a slow page).
                        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if c.out else 0)
                    if c.protocol.state is not self._open and c in self._clients:  # closing: no more frames
                        self._clients = tuple(k for k in self._clients if k is not c)
                    if not ok or (c.shut_at is not None and now - c.shut_at > CLOSE_GRACE):
                        self._drop(sel, conns, c)
                        continue
                    if done:  # everything sent: half-close, then the peer's end of stream drops it
                        c.eof, c.shut_at = False, now
                        try:
                            c.sock.shutdown(socket.SHUT_WR)
                        except OSError:
                            self._drop(sel, conns, c)
                            continue
                    if events != c.events:
                        sel.modify(c.sock, events)
                        c.events = events
            for c in list(conns.values()):  # shutting down: a close for every page, what is buffered first
                with c.lock:
                    if c.protocol.state is self._open:
                        c.protocol.send_close(1001, "tracking ended")
                    for data in c.protocol.data_to_send():
                        c.out += data
                    try:
                        c.sock.setblocking(True)
                        c.sock.settimeout(1.0)
                        c.sock.sendall(c.out)
                        c.sock.shutdown(socket.SHUT_WR)
                    except OSError:
                        pass
                self._drop(sel, conns, c)
        finally:
            sel.close()
            for s in (self._listener, self._wake_r, self._wake_w):
                s.close()

    def _accept(self, sel, conns: dict) -> None:
        try:
            sock, _ = self._listener.accept()
        except OSError:  # the client went away before we took it
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # small frames at 30 Hz: no Nagle delay
        conns[sock] = _Connection(sock, self._protocol(max_size=1 << 16))
        sel.register(sock, selectors.EVENT_READ)

    def _receive(self, sel, conns: dict, c: _Connection) -> None:
        try:
            data = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        with c.lock:
            c.heard = time.monotonic()
            if data:
                c.protocol.receive_data(data)
            else:
                c.protocol.receive_eof()
            for event in c.protocol.events_received():
                if isinstance(event, self._request):  # the page, the stream's handshake or a 404
                    self._respond(c, event)
            ok = c.write()
        if not data or not ok:
            self._drop(sel, conns, c)

    def _respond(self, c: _Connection, request) -> None:
        """Answer the HTTP request (caller holds ``c.lock``)."""
        path = request.path.split("?", 1)[0]
        if path == "/stream":
            response = c.protocol.accept(request)
            c.protocol.send_response(response)
            if response.status_code == 101:
                c.scene = self.scene
                c.protocol.send_text(json.dumps({"type": "hello", "scene": c.scene}).encode())
                self._clients = (*self._clients, c)
            return
        if path in ("/", "/index.html"):
            headers = self._headers([("Content-Type", "text/html; charset=utf-8"),
                                     ("Content-Length", str(len(self.html))), ("Connection", "close")])  # fmt: skip
            c.protocol.send_response(self._response(200, "OK", headers, self.html))
            return
        c.protocol.send_response(c.protocol.reject(http.HTTPStatus.NOT_FOUND, "not found\n"))

    def _drop(self, sel, conns: dict, c: _Connection) -> None:
        self._clients = tuple(k for k in self._clients if k is not c)
        if conns.pop(c.sock, None) is not None:
            sel.unregister(c.sock)
        c.sock.close()


def _family(host: str) -> int:
    return socket.AF_INET6 if ":" in host else socket.AF_INET
