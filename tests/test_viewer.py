"""The 3D web viewer: the scene built from a result JSON, the page in a real headless browser (skeletons drawn in
their colours, the timeline and the track toggles change the picture), the CLI's errors."""

from __future__ import annotations

import json
import socket
import time
import urllib.request

import numpy as np
import pytest

from tests.browser import Browser, chromium_path, colour_pixels
from wtrack.cli import main
from wtrack.config import TrackerConfig
from wtrack.pipeline import Outputs, run
from wtrack.synth import PersonSpec, make_scene
from wtrack.tracker import Tracker
from wtrack.viewer import ViewerServer, load_scene, page_html, scene_from_result, track_colour

REPORT_AT_ONCE = TrackerConfig(confirm_frames=1)
"""Tracks reported from their first frame (not tentative first): these tests count frames and messages."""

FRAMES = 40


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> dict:
    """A tracked three-person scene written as result JSON; returns {path, doc}."""
    people = [
        PersonSpec(1.70, (-1.6, 4.5), (-0.2, 4.5), motion="walk"),
        PersonSpec(1.80, (1.5, 5.5), (0.2, 5.2), motion="walk", phase=1.0),
        PersonSpec(1.65, (0.2, 7.0), (0.2, 7.0), motion="wave", facing=-np.pi / 2),
    ]
    scene = make_scene(people, FRAMES, layout="body25", fps=30.0, noise_px=1.0, seed=3)
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    path = tmp_path_factory.mktemp("viewer") / "result.json"
    run(tracker, ((d, None, None) for d in scene.frames), 30.0, Outputs(json=path), progress=False)
    return {"path": path, "doc": json.loads(path.read_text())}


def test_scene_matches_the_result(result):
    doc = result["doc"]
    scene = scene_from_result(doc)
    assert scene["frames"] == [f["index"] for f in doc["frames"]]
    assert [t["id"] for t in scene["tracks"]] == [t["id"] for t in doc["tracks"]]
    track = scene["tracks"][0]
    k = len(track["frames"]) // 2
    person = next(p for p in doc["frames"][track["frames"][k]]["persons"] if p["id"] == track["id"])
    np.testing.assert_allclose(np.reshape(track["joints"][k], (-1, 3)), person["joints_world"], atol=1e-4)
    assert track["colour"] == track_colour(track["id"])
    assert scene["floor"]["z"] == 0.0  # the synthetic camera has extrinsics: the world floor
    # The frustum starts at the camera's centre in the world.
    cam = doc["camera"]
    centre = -np.array(cam["R"]).T @ np.array(cam["t"])
    np.testing.assert_allclose(scene["camera"]["centre"], centre, atol=1e-3)


def test_scene_without_extrinsics_uses_the_stage_world(result):
    doc = json.loads(json.dumps(result["doc"]))
    for key in ("R", "t"):
        doc["camera"].pop(key)
    for f in doc["frames"]:
        for p in f["persons"]:
            p.pop("joints_world")
    scene = scene_from_result(doc)
    first = doc["frames"][0]["persons"][0]
    jc = np.array(first["joints_cam"])
    expect = np.stack([jc[:, 0], jc[:, 2], -jc[:, 1]], axis=1)  # x, z, −y: camera level, Z up
    np.testing.assert_allclose(np.reshape(scene["tracks"][0]["joints"][0], (-1, 3)), expect, atol=1e-4)


@pytest.mark.parametrize(
    "mangle, message",
    [
        (lambda d: d.pop("joint_parents"), "missing field 'joint_parents'"),
        (lambda d: d["frames"][0]["persons"][0].__setitem__("joints_world", [[0, 0]]), "joints of shape"),
        (lambda d: d.__setitem__("fps", 0), "fps must be > 0"),
        (lambda d: d.__setitem__("camera", {"fx": 1}), "missing field"),
    ],
)
def test_malformed_results_are_refused_in_one_line(result, tmp_path, capsys, mangle, message):
    doc = json.loads(json.dumps(result["doc"]))
    mangle(doc)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    assert main(["view", str(p), "--html", str(tmp_path / "out.html")]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and message in err, err
    assert not (tmp_path / "out.html").exists()


def test_view_refuses_other_files(tmp_path, capsys):
    usd = tmp_path / "x.usda"
    usd.write_text("#usda 1.0\n")
    assert main(["view", str(usd), "--html", str(tmp_path / "o.html")]) != 0
    assert "reads wtrack result JSON" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "missing.json")]) != 0
    assert "missing.json" in capsys.readouterr().err


def test_view_port_in_use(result, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["view", str(result["path"]), "--port", str(port), "--no-browser"]) != 0
    err = capsys.readouterr().err
    assert f"--port {port}" in err and "in use" in err


def test_server_serves_the_page_and_video_ranges(result, tmp_path):
    video = tmp_path / "v.mp4"
    video.write_bytes(bytes(range(256)) * 40)
    server = ViewerServer(page_html(load_scene(result["path"]), video="/video"), video=video, port=0)
    try:
        page = urllib.request.urlopen(server.url, timeout=10).read().decode()
        assert "window.WTRACK_SCENE" in page and 'src="/video"' in page and "three-bundle" in page
        req = urllib.request.Request(server.url + "video", headers={"Range": "bytes=100-199"})
        with urllib.request.urlopen(req, timeout=10) as r:
            assert r.status == 206 and r.headers["Content-Range"] == f"bytes 100-199/{256 * 40}"
            assert r.read() == (bytes(range(256)) * 40)[100:200]
    finally:
        server.close()


needs_browser = pytest.mark.skipif(chromium_path() is None, reason="no chromium (apt-get install -y chromium)")


def _view_region(b: Browser, shot: np.ndarray) -> np.ndarray:
    """The screenshot with the panel (track list, whose swatches carry the colours) and the timeline bar blanked, so
    that only what WebGL drew is counted."""
    out = shot.copy()
    for element in ("panel", "bar"):
        r = b.evaluate(f"(() => {{ const r = document.getElementById('{element}').getBoundingClientRect(); "
                       "return [r.left, r.top, r.right, r.bottom]; })()")  # fmt: skip
        x0, y0, x1, y1 = (int(round(v)) for v in r)
        out[max(y0 - 2, 0) : y1 + 2, max(x0 - 2, 0) : x1 + 2] = 0
    return out


@needs_browser
def test_viewer_draws_every_track_and_follows_the_timeline(result):
    scene = load_scene(result["path"])
    server = ViewerServer(page_html(scene), port=0)
    try:
        with Browser() as b:
            b.open(server.url)
            assert b.evaluate("window.wtrackFrame") == scene["frames"][0]
            first = _view_region(b, b.screenshot())
            drawn = {t["id"]: colour_pixels(first, t["colour"]) for t in scene["tracks"]}
            assert all(n > 150 for n in drawn.values()), (drawn, b.console)
            # Drag the timeline's thumb most of the way: another frame, another picture.
            r = b.evaluate("(() => { const r = document.getElementById('slider').getBoundingClientRect(); "
                           "return [r.left, r.top, r.width, r.height]; })()")  # fmt: skip
            y = r[1] + r[3] / 2
            b.drag(r[0] + 4, y, r[0] + 0.8 * r[2], y)
            moved = b.evaluate("window.wtrackFrame")
            assert moved > scene["frames"][0] + FRAMES // 2, moved
            later = _view_region(b, b.screenshot())
            changed = (np.abs(later.astype(int) - first.astype(int)).max(axis=-1) > 30).mean()
            assert changed > 0.002, changed
            # Untick the first track: its colour leaves the picture, the others stay.
            tid = scene["tracks"][0]["id"]
            box = b.evaluate(f"(() => {{ const r = document.querySelector('input[data-id=\"{tid}\"]')"
                             ".getBoundingClientRect(); "
                             "return [r.left + r.width / 2, r.top + r.height / 2]; })()")  # fmt: skip
            b.click(*box)
            hidden = _view_region(b, b.screenshot())
            assert colour_pixels(hidden, scene["tracks"][0]["colour"]) < 10
            assert colour_pixels(hidden, scene["tracks"][1]["colour"]) > 150
            assert not b.console, b.console
    finally:
        server.close()


@needs_browser
def test_self_contained_html_file(result, tmp_path):
    out = tmp_path / "view.html"
    assert main(["view", str(result["path"]), "--html", str(out)]) == 0
    with Browser() as b:
        b.open(out.as_uri())
        shot = _view_region(b, b.screenshot())
        scene = load_scene(result["path"])
        assert all(colour_pixels(shot, t["colour"]) > 150 for t in scene["tracks"])


@needs_browser
def test_live_page_draws_streamed_frames_and_shows_latency():
    from wtrack import live

    people = [PersonSpec(1.75, (-0.8, 4.5), (0.6, 4.5), motion="walk"), PersonSpec(1.6, (1.2, 5.0), (1.2, 5.0))]
    scene = make_scene(people, 20, layout="body25", fps=30.0, seed=5)
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    server = live.live_server(tracker.skeleton, tracker.camera, 30.0, "127.0.0.1:0")
    try:
        with Browser() as b:
            b.open(server.url)
            deadline = time.time() + 10
            while not b.evaluate("document.getElementById('live').textContent.includes('connecting') === false"):
                assert time.time() < deadline
                time.sleep(0.05)
            ids = set()
            for det in scene.frames:
                states = tracker.update(det)
                ids |= {s.id for s in states}
                server.send(det.index, states, tracker.camera)
                time.sleep(0.01)
            deadline = time.time() + 10
            while b.evaluate("window.wtrackFrame") != scene.frames[-1].index:
                assert time.time() < deadline, b.console
                time.sleep(0.05)
            shot = _view_region(b, b.screenshot())
            assert all(colour_pixels(shot, track_colour(i)) > 150 for i in ids)
            status = b.evaluate("document.getElementById('live').textContent")
            assert "latency" in status and "20 frames" in status, status
            assert not b.console, b.console
    finally:
        server.close()


def _avi(path, frames: int = 12) -> None:
    import cv2

    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    for k in range(frames):
        w.write(np.full((240, 320, 3), 20 * k % 255, np.uint8))
    w.release()


def test_video_the_browser_cannot_play_is_converted_beside_the_page(result, tmp_path, capsys):
    from wtrack.viewer import browser_video

    avi = tmp_path / "in.avi"
    _avi(avi)
    out = tmp_path / "page.html"
    assert main(["view", str(result["path"]), "--html", str(out), "--video", str(avi)]) == 0
    copy = tmp_path / "page_video.webm"
    assert copy.stat().st_size > 0 and 'src="page_video.webm"' in out.read_text()
    assert browser_video(copy) == copy  # a WebM (VP8) is played as it is
    assert "converting" in capsys.readouterr().err
    assert main(["view", str(result["path"]), "--html", str(out), "--video", str(tmp_path / "none.mp4")]) != 0
    assert "--video" in capsys.readouterr().err


def test_view_serves_until_sigterm_and_cleans_up(result, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import tempfile

    avi = tmp_path / "in.avi"
    _avi(avi)
    before = set(os.listdir(tempfile.gettempdir()))
    proc = subprocess.Popen([sys.executable, "-m", "wtrack.cli", "view", str(result["path"]), "--port", "0",
                             "--no-browser", "--video", str(avi)], stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        line = proc.stdout.readline()
        assert line.startswith("viewer at http://127.0.0.1:"), line
        url = line.split()[2]
        assert "WTRACK_SCENE" in urllib.request.urlopen(url, timeout=10).read().decode()
        with urllib.request.urlopen(url + "video", timeout=10) as r:
            assert r.headers["Content-Type"] == "video/webm" and len(r.read()) > 0
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        proc.kill()
    left = {n for n in set(os.listdir(tempfile.gettempdir())) - before if n.startswith("wtrack_view_")}
    assert not left, left


def test_viewer_reads_wtracks_glb_like_its_json(tmp_path, capsys):
    """A GLB written by --gltf gives the viewer the same skeletons as the result JSON (within 1 mm), the same
    frames and the camera; a GLB wtrack did not write is refused in one line."""
    pytest.importorskip("pygltflib")
    from wtrack.export import to_gltf, to_json
    from wtrack.record import Recording

    # One recording written both ways.
    people = [
        PersonSpec(1.70, (-1.6, 4.5), (-0.2, 4.5), motion="walk"),
        PersonSpec(1.80, (1.5, 5.5), (0.2, 5.2), motion="walk", phase=1.0),
    ]
    scene = make_scene(people, 30, layout="body25", fps=30.0, noise_px=1.0, seed=3)
    tracker = Tracker(scene.camera, REPORT_AT_ONCE, layout="body25")
    rec = Recording.for_tracker(tracker, 30.0)
    for det in scene.frames:
        rec.add(det.index, tracker.update(det))
    shown = rec.for_export()
    to_json(shown, tmp_path / "r.json")
    to_gltf(shown, tmp_path / "r.glb")
    a, b = load_scene(tmp_path / "r.json"), load_scene(tmp_path / "r.glb")
    assert [t["id"] for t in a["tracks"]] == [t["id"] for t in b["tracks"]] and a["frames"] == b["frames"]
    for ta, tb in zip(a["tracks"], b["tracks"], strict=True):
        assert ta["frames"] == tb["frames"]
        for ja, jb, lost in zip(ta["joints"], tb["joints"], ta["lost"], strict=True):
            if not lost:
                np.testing.assert_allclose(ja, jb, atol=1e-3)
    np.testing.assert_allclose(b["camera"]["centre"], a["camera"]["centre"], atol=1e-3)
    np.testing.assert_allclose(b["camera"]["corners"], a["camera"]["corners"], atol=2e-3)
    assert main(["view", str(tmp_path / "r.glb"), "--html", str(tmp_path / "g.html")]) == 0
    import pygltflib

    foreign = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"))
    foreign.save_binary(str(tmp_path / "other.glb"))
    capsys.readouterr()
    assert main(["view", str(tmp_path / "other.glb"), "--html", str(tmp_path / "o.html")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "other.glb" in err and "not a GLB written by wtrack" in err
