"""Live output: the VMC stream received by a python-osc server (bone rotations of two people against the tracked
joints), the WebSocket stream received by a client (poses, ids, timing), a slow or absent receiver never blocking,
and the one-line errors."""

from __future__ import annotations

import dataclasses
import json
import socket
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wtrack import live
from wtrack.config import TrackerConfig
from wtrack.pipeline import Outputs, run
from wtrack.record import stage_transform
from wtrack.synth import PersonSpec, make_scene
from wtrack.tracker import Tracker
from wtrack.types import TrackStatus

REPORT_AT_ONCE = TrackerConfig(confirm_frames=1)
"""Tracks reported from their first frame (not tentative first): these tests count frames and messages."""

FRAMES = 30
FPS = 30.0

# Unity's axes, written out here independently of wtrack.live.vmc: world (Z up) → Unity (Y up, left-handed).
TO_UNITY = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
PARENT = {"Spine": "Hips", "Chest": "Spine", "Neck": "Chest", "Head": "Neck"}
for side in ("Left", "Right"):
    PARENT.update({f"{side}Shoulder": "Chest", f"{side}UpperArm": f"{side}Shoulder",
                   f"{side}LowerArm": f"{side}UpperArm", f"{side}Hand": f"{side}LowerArm",
                   f"{side}UpperLeg": "Hips", f"{side}LowerLeg": f"{side}UpperLeg", f"{side}Foot": f"{side}LowerLeg",
                   f"{side}Toes": f"{side}Foot"})  # fmt: skip
# Each limb bone: (its start joint, its end joint, its direction in the T-pose in Unity's axes).
LIMBS = {
    "LeftUpperArm": ("l_shoulder", "l_elbow", (-1, 0, 0)), "LeftLowerArm": ("l_elbow", "l_wrist", (-1, 0, 0)),
    "RightUpperArm": ("r_shoulder", "r_elbow", (1, 0, 0)), "RightLowerArm": ("r_elbow", "r_wrist", (1, 0, 0)),
    "LeftUpperLeg": ("l_hip", "l_knee", (0, -1, 0)), "LeftLowerLeg": ("l_knee", "l_ankle", (0, -1, 0)),
    "RightUpperLeg": ("r_hip", "r_knee", (0, -1, 0)), "RightLowerLeg": ("r_knee", "r_ankle", (0, -1, 0)),
    "Spine": ("spine", "chest", (0, 1, 0)), "Neck": ("neck", "head", (0, 1, 0)),
}  # fmt: skip


def _scene():
    people = [
        PersonSpec(1.72, (-1.2, 5.0), (0.8, 5.2), motion="walk"),
        PersonSpec(1.66, (1.3, 4.2), (1.3, 4.2), motion="wave", facing=-np.pi / 2),
    ]
    return make_scene(people, FRAMES, layout="body25", fps=FPS, noise_px=0.5, seed=11)


def _free_ports(count: int) -> int:
    """A base port with ``count`` consecutive free UDP ports."""
    for _ in range(200):
        base = int(np.random.default_rng().integers(20000, 60000))
        socks = []
        try:
            for k in range(count):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


class Receiver:
    """A python-osc UDP server that groups VMC bone messages by /VMC/Ext/T (one dict per frame)."""

    def __init__(self, port: int) -> None:
        from pythonosc.dispatcher import Dispatcher
        from pythonosc.osc_server import BlockingOSCUDPServer

        self.frames: dict[float, dict] = {}
        self._t = None
        d = Dispatcher()
        d.map("/VMC/Ext/T", self._time)
        d.map("/VMC/Ext/Bone/Pos", self._bone)
        d.map("/VMC/Ext/OK", lambda *a: None)
        d.map("/VMC/Ext/Root/Pos", lambda *a: None)
        self.server = BlockingOSCUDPServer(("127.0.0.1", port), d)
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def _time(self, _addr, t) -> None:
        self._t = round(float(t) * FPS)
        self.frames[self._t] = {}

    def _bone(self, _addr, name, px, py, pz, qx, qy, qz, qw) -> None:
        self.frames[self._t][name] = (np.array([px, py, pz]), np.array([qx, qy, qz, qw]))

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


def _world(bones: dict) -> dict:
    """World rotations (Unity axes) composed down the hierarchy from the local ones."""
    out = {"Hips": Rotation.from_quat(bones["Hips"][1])}
    for name in PARENT:  # parents come first in PARENT's order
        out[name] = out[PARENT[name]] * Rotation.from_quat(bones[name][1])
    return out


def test_vmc_stream_matches_the_tracked_joints():
    pytest.importorskip("pythonosc")
    scene = _scene()
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    base = _free_ports(2)
    receivers = [Receiver(base), Receiver(base + 1)]
    sender = live.vmc_sender(tracker.skeleton, FPS, f"127.0.0.1:{base}", people=2)
    seen: dict[int, dict[int, object]] = {}  # frame -> slot -> state

    def record(det, states):
        seen[det.index] = {sender.slots[s.id]: s for s in states if s.id in sender.slots}

    try:
        run(tracker, ((d, None, None) for d in scene.frames), FPS, Outputs(), progress=False, on_frame=record,
            streams=[sender])  # fmt: skip
        time.sleep(0.3)  # the last datagrams on their way through loopback
    finally:
        for r in receivers:
            r.close()
    assert sender.dropped == 0 and sender.sent == 2 * FRAMES
    names = tracker.skeleton.joint_names
    A, b = stage_transform(tracker.camera)
    worst = 0.0
    for slot, rec in enumerate(receivers):
        assert sorted(rec.frames) == list(range(FRAMES)), f"slot {slot}: frames {sorted(rec.frames)}"
        for f, bones in rec.frames.items():
            state = seen[f][slot]
            joints = TO_UNITY @ (state.joints_cam @ A.T + b).T  # [3, J] in Unity's axes
            np.testing.assert_allclose(bones["Hips"][0], joints[:, 0], atol=1e-3)
            world = _world(bones)
            for bone, (j0, j1, t_dir) in LIMBS.items():
                want = joints[:, names.index(j1)] - joints[:, names.index(j0)]
                got = world[bone].apply(np.array(t_dir, float))
                cos = got @ want / np.linalg.norm(want) / np.linalg.norm(got)
                worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1)))))
            # The hips' full rotation (twist included): the body frame's up and forward in Unity's axes.
            rot = tracker.skeleton.joint_rotations(state.dof, state.root_base)[0]
            body_to_unity = np.diag([-1.0, 1.0, 1.0])  # body left = +x, Unity right = +x
            want = TO_UNITY @ A @ rot @ body_to_unity
            err = (world["Hips"] * Rotation.from_matrix(want).inv()).magnitude()
            worst = max(worst, float(np.degrees(err)))
    assert worst < 1.0, f"worst bone off by {worst:.3f} deg"


def test_vmc_slots_follow_the_tracks():
    pytest.importorskip("pythonosc")
    from wtrack.live.vmc import VMCSender

    scene = _scene()
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    sender = VMCSender(tracker.skeleton, FPS, "127.0.0.1", _free_ports(1), people=1)
    try:
        states = tracker.update(scene.frames[0])
        assert len(states) == 2
        first = sender.assign(states)
        assert [slot for slot, _ in first] == [0]  # one avatar: the second person waits
        assert sender.assign([s for s in states if s.id != first[0][1].id])[0][0] == 0  # the slot is freed
        # A track that is lost for a while keeps its slot (its avatar holds still) and is not sent meanwhile.
        sender.slots.clear()
        both = VMCSender(tracker.skeleton, FPS, "127.0.0.1", _free_ports(2), people=2)
        try:
            both.assign(states)
            kept = dict(both.slots)
            lost = [dataclasses.replace(s, status=TrackStatus.LOST) if s.id == states[0].id else s for s in states]
            sent = both.frame(lost, tracker.camera)
            assert both.slots == kept and [k for k, *_ in sent] == [kept[states[1].id]]
        finally:
            both.close()
    finally:
        sender.close()


def test_websocket_stream_matches_the_tracked_joints():
    from websockets.sync.client import connect

    scene = _scene()
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    server = live.live_server(tracker.skeleton, tracker.camera, FPS, "127.0.0.1:0")
    page = urllib.request.urlopen(server.url, timeout=10).read().decode()
    assert "<title>wtrack viewer</title>" in page and "WebSocket" in page
    messages: list[dict] = []
    with connect(f"ws://127.0.0.1:{server.port}/stream") as ws:
        messages.append(json.loads(ws.recv(timeout=10)))

        def read():
            try:
                while True:
                    messages.append(json.loads(ws.recv(timeout=20)))
            except Exception:  # noqa: BLE001 (the server closed the stream)
                pass

        reader = threading.Thread(target=read)
        reader.start()
        seen: dict[int, list] = {}
        run(tracker, ((d, None, None) for d in scene.frames), FPS, Outputs(), progress=False,
            on_frame=lambda det, states: seen.__setitem__(det.index, states), streams=[server])  # fmt: skip
        reader.join(timeout=20)
    hello, frames = messages[0], [m for m in messages[1:] if m["type"] == "frame"]
    assert hello["type"] == "hello" and hello["scene"]["joint_names"] == list(tracker.skeleton.joint_names)
    assert [m["index"] for m in frames] == list(range(FRAMES))
    for m in frames:
        states = {s.id: s for s in seen[m["index"]]}
        assert sorted(p["id"] for p in m["persons"]) == sorted(states)
        for p in m["persons"]:
            np.testing.assert_allclose(np.reshape(p["joints"], (-1, 3)), states[p["id"]].joints_world, atol=2e-4)
        assert m["t_read"] <= m["t_sent"] <= time.time()
    assert server.dropped == 0


def _serving_one_frame():
    """A tracker with its first frame's states and a live server on a free port (close it when done)."""
    scene = _scene()
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    states = tracker.update(scene.frames[0])
    return tracker, states, live.live_server(tracker.skeleton, tracker.camera, FPS, "127.0.0.1:0")


def test_a_client_that_does_not_read_is_skipped_not_waited_for(monkeypatch):
    """A page that stops reading: its frames are dropped (counted) and send() never waits for it."""
    from websockets.sync.client import connect

    from wtrack.live import websocket as ws_module

    monkeypatch.setattr(ws_module, "WRITE_LIMIT", 4096)
    tracker, states, server = _serving_one_frame()
    try:
        with connect(f"ws://127.0.0.1:{server.port}/stream", max_queue=1, close_timeout=0.5) as ws:
            ws.recv(timeout=10)  # the hello, then nothing more is read
            big = states * 40  # ~250 kB per message: the socket buffers fill within a few frames
            for i in range(200):
                server.send(i, big, tracker.camera)
                time.sleep(0.002)
            deadline = time.time() + 10
            while server.dropped == 0 and time.time() < deadline:
                server.send(0, big, tracker.camera)
                time.sleep(0.01)
            assert server.dropped > 0
    finally:
        server.close()


def _handshake_only(port: int) -> socket.socket:
    """A TCP client that completes the WebSocket handshake and then never reads nor answers (a frozen page)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=5)
    sock.sendall(b"GET /stream HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                 b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n")  # fmt: skip
    assert sock.recv(4096).startswith(b"HTTP/1.1 101")
    return sock


def test_pages_that_go_silent_or_vanish_are_dropped_and_live_ones_kept(monkeypatch):
    """Keep-alive pings: a page that answers stays, one that never answers is closed after the timeout, one whose
    socket vanished is removed; the tracking side goes on sending to the rest. Unknown paths get a 404."""
    from websockets.sync.client import connect

    from wtrack.live import websocket as ws_module

    monkeypatch.setattr(ws_module, "PING_INTERVAL", 0.1)
    monkeypatch.setattr(ws_module, "PING_TIMEOUT", 0.5)
    tracker, states, server = _serving_one_frame()
    try:
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(server.url + "nothing", timeout=5)
        with connect(f"ws://127.0.0.1:{server.port}/stream") as ws:  # answers pings from its own thread
            assert json.loads(ws.recv(timeout=5))["type"] == "hello"
            silent, gone = _handshake_only(server.port), _handshake_only(server.port)
            gone.close()
            deadline = time.time() + 10
            while len(server._clients) != 1 and time.time() < deadline:
                server.send(0, states, tracker.camera)
                time.sleep(0.05)
            assert len(server._clients) == 1  # the silent one timed out, the vanished one went at once
            time.sleep(0.5)  # several ping intervals: the answering page is kept
            server.send(7, states, tracker.camera)
            while (m := json.loads(ws.recv(timeout=5)))["index"] != 7:
                pass
            assert m["type"] == "frame" and len(server._clients) == 1
            silent.close()
    finally:
        server.close()


def test_a_camera_change_reaches_every_page_even_one_that_skipped_it(monkeypatch):
    """The self-calibration moves the world: each page gets one ``camera`` message with the new scene before the next
    frame, also a page whose frames were being skipped when it happened (it gets it once it takes frames again)."""
    from websockets.sync.client import connect

    from wtrack import Camera
    from wtrack.live import websocket as ws_module

    tracker, states, server = _serving_one_frame()
    c = tracker.camera
    moved = Camera(c.fx, c.fy, c.cx, c.cy, c.width, c.height, R=c.R, t=c.t + np.array([0.0, 0.0, 0.5]))
    try:
        with connect(f"ws://127.0.0.1:{server.port}/stream") as ws:
            hello = json.loads(ws.recv(timeout=5))
            server.send(0, states, tracker.camera)
            assert json.loads(ws.recv(timeout=5))["type"] == "frame"  # same world: no camera message
            monkeypatch.setattr(ws_module, "WRITE_LIMIT", -1)  # as if this page had fallen behind
            server.send(1, states, moved)
            monkeypatch.setattr(ws_module, "WRITE_LIMIT", 1 << 20)
            server.send(2, states, moved)
            got = [json.loads(ws.recv(timeout=5)) for _ in range(2)]
            assert [m["type"] for m in got] == ["camera", "frame"] and got[1]["index"] == 2
            assert got[0]["scene"]["camera"] != hello["scene"]["camera"]
            server.send(3, states, moved)
            assert json.loads(ws.recv(timeout=5))["index"] == 3  # once only
    finally:
        server.close()


def test_serve_port_in_use_and_bad_addresses():
    scene = _scene()
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ValueError, match=f"--serve {port}: port {port} on 127.0.0.1 is in use"):
            live.live_server(tracker.skeleton, tracker.camera, FPS, f"127.0.0.1:{port}")
    with pytest.raises(ValueError, match="--vmc nowhere: expected HOST:PORT"):
        live.vmc_sender(tracker.skeleton, FPS, "nowhere")
    with pytest.raises(ValueError, match="outside 0-65535"):
        live.vmc_sender(tracker.skeleton, FPS, "127.0.0.1:70000")
    with pytest.raises(ValueError, match="--vmc-people"):
        live.vmc_sender(tracker.skeleton, FPS, "127.0.0.1:39539", people=0)


def test_vmc_needs_a_humanoid_skeleton():
    from wtrack import load_skeleton

    arm = load_skeleton("examples/robot_arm.json")
    with pytest.raises(ValueError, match="is not humanoid"):
        live.vmc_sender(arm, FPS, "127.0.0.1:39539")


def test_vmc_bundle_bytes_are_python_osc_s():
    """The bundle assembled from python-osc's encoders is byte for byte what its OscBundleBuilder makes."""
    pytest.importorskip("pythonosc")
    from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
    from pythonosc.osc_message_builder import OscMessageBuilder

    from wtrack.live.vmc import HUMANOID_BONES, bundle, matrix_to_quat

    names = list(HUMANOID_BONES.values())
    rot = Rotation.random(len(names), random_state=1)
    pos = np.random.default_rng(1).normal(size=(len(names), 3))
    hips = np.array([0.5, 0.9, 4.0])
    b = OscBundleBuilder(IMMEDIATELY)

    def add(address, *args):
        m = OscMessageBuilder(address)
        for a in args:
            m.add_arg(a)
        b.add_content(m.build())

    add("/VMC/Ext/OK", 1)
    add("/VMC/Ext/T", 1.25)
    add("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    quats = matrix_to_quat(rot.as_matrix())  # the sign bundle() picks
    for k, (name, q) in enumerate(zip(names, quats, strict=True)):
        p = hips if k == 0 else pos[k]
        add("/VMC/Ext/Bone/Pos", name, *map(float, p), *map(float, q))
    assert bundle(names, rot.as_matrix(), pos, hips, 1.25) == b.build().dgram


def test_matrix_to_quat_matches_scipy():
    from wtrack.live.vmc import matrix_to_quat

    rots = Rotation.concatenate([Rotation.random(500, random_state=2), Rotation.from_rotvec(
        [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0], [np.pi - 1e-9, 0, 0]])])  # fmt: skip
    q = matrix_to_quat(rots.as_matrix())
    ref = rots.as_quat()
    ref = np.where(ref[:, 3:4] < 0, -ref, ref)
    dot = np.abs(np.sum(q * ref, axis=1))  # q and -q are the same rotation (w = 0 cases)
    np.testing.assert_allclose(dot, 1.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    # Leading dimensions (people × bones) give each rotation's own quaternion.
    np.testing.assert_array_equal(matrix_to_quat(rots.as_matrix()[:500].reshape(5, 100, 3, 3)).reshape(500, 4), q[:500])


def test_quat_to_matrix_matches_scipy():
    from wtrack.skeleton import quat_to_matrix

    q = Rotation.random(300, random_state=4).as_quat()
    np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-14)
    np.testing.assert_allclose(quat_to_matrix(q.reshape(3, 100, 4)).reshape(300, 3, 3),
                               Rotation.from_quat(q).as_matrix(), atol=1e-14)  # fmt: skip


def test_cli_streams_vmc_and_reports_it(tmp_path, capsys):
    """`wtrack track --keypoints ... --vmc` streams every tracked person-frame and says so; no file is written
    unless asked for."""
    from wtrack.cli import main
    from wtrack.io.keypoints import write_npz

    scene = _scene()
    npz = write_npz(tmp_path / "kp.npz", scene.frames, fps=FPS)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    base = _free_ports(2)
    socks = []
    for k in range(2):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", base + k))
        s.settimeout(0.5)
        socks.append(s)
    try:
        rc = main(["track", "--keypoints", str(npz), "--camera", str(cam), "--vmc", f"127.0.0.1:{base}",
                   "--vmc-people", "2", "--quiet"])  # fmt: skip
        got = [0, 0]
        for k, s in enumerate(socks):
            try:
                while True:
                    s.recv(65536)
                    got[k] += 1
            except TimeoutError:
                pass
    finally:
        for s in socks:
            s.close()
    out = capsys.readouterr()
    assert rc == 0
    shown = FRAMES - (TrackerConfig().confirm_frames - 1)  # tracks are reported once confirmed
    assert got == [shown, shown], got
    assert f"VMC: {2 * shown} person-frames sent, 0 dropped" in out.out
    assert f"127.0.0.1:{base}-{base + 1}" in out.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam.json", "kp.npz"]  # streaming only: no default file


def test_missing_live_extra_is_one_line(monkeypatch):
    import sys

    from wtrack import load_skeleton

    for name in [m for m in sys.modules if m == "pythonosc" or m.startswith("pythonosc.")] or ["pythonosc"]:
        monkeypatch.setitem(sys.modules, name, None)  # as if python-osc were not installed
    monkeypatch.delitem(sys.modules, "wtrack.live.vmc", raising=False)
    with pytest.raises(ValueError, match=r"--vmc needs the python-osc package: pip install 'wtrack\[live\]'"):
        live.vmc_sender(load_skeleton(), FPS, "127.0.0.1:39539")
    monkeypatch.setitem(sys.modules, "websockets.server", None)
    scene = _scene()
    with pytest.raises(ValueError, match=r"--serve needs the websockets package"):
        live.live_server(load_skeleton(), scene.camera, FPS, "127.0.0.1:0")


def test_cli_serve_port_in_use_is_one_line(tmp_path, capsys):
    """A port in use is reported before tracking starts: a one-line error naming the option, exit 2."""
    from wtrack.cli import main
    from wtrack.io.keypoints import write_npz

    npz = write_npz(tmp_path / "kp.npz", _scene().frames, fps=FPS)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = main(["track", "--keypoints", str(npz), "--size", "1280x720", "--serve", str(port), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("wtrack: error:")]
    assert rc == 2 and len(errors) == 1 and f"--serve {port}" in errors[0] and "in use" in errors[0], err
    assert errors[0] == err[-1] and "Traceback" not in "\n".join(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.npz"]
