"""Interrupts: SIGINT and SIGTERM stop tracking and still write a complete, valid set of outputs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from wtrack.io.keypoints import write_npz
from wtrack.pipeline import deferred_signals
from wtrack.synth import PersonSpec, make_scene


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_tracking_writes_what_was_tracked(tmp_path, signum, code):
    """A run stopped by SIGTERM (``timeout``, ``docker stop``) or SIGINT exits 143 / 130 with the JSON, USD and BVH
    of the frames tracked so far, all valid, and no temporary files."""
    people = [PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.5)), PersonSpec(1.8, (2.0, 6.0), (-2.0, 6.0), phase=1.0)]
    write_npz(tmp_path / "kp.npz", make_scene(people, 1500, layout="body25", noise_px=1.0).frames, fps=30.0)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "wtrack.cli", "track", "--keypoints", str(tmp_path / "kp.npz"), "--size", "1280x720",
           "--out", str(out / "r.json"), "--usd", str(out / "r.usda"), "--bvh", str(out / "bvh")]  # fmt: skip
    out.mkdir()
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    # The progress bar prints a line every 10%: signal once tracking is under way.
    for line in proc.stderr:
        if "tracking [" in line and "/1500 frames" in line:
            break
    time.sleep(0.3)
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    doc = json.loads((out / "r.json").read_text())
    assert 0 < len(doc["frames"]) < 1500
    from pxr import Usd

    assert Usd.Stage.Open(str(out / "r.usda")).GetPrimAtPath("/World/Person_0")
    assert sorted(p.name for p in (out / "bvh").iterdir()) == ["index.json", "person_0.bvh", "person_1.bvh"]
    assert not [p for p in out.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


def test_signals_during_writing_wait_for_it():
    """Inside the export block a SIGTERM is recorded, not raised: the outputs are finished first."""
    with deferred_signals() as seen:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        finished = True
    assert finished and seen == [signal.SIGTERM]


@pytest.mark.parametrize("when", ["tracking", "export", "offline"])
def test_two_signals_in_a_row_still_leave_complete_outputs(tmp_path, when):
    """SIGINT then SIGTERM in quick succession — while tracking, while the exports are being written, or during the
    offline refinement — leave a complete, valid set of outputs (of the frames tracked) and no temporary files:
    the second signal does not cut the writing short."""
    frames = 900
    people = [PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.5)), PersonSpec(1.8, (2.0, 6.0), (-2.0, 6.0), phase=1.0)]
    write_npz(tmp_path / "kp.npz", make_scene(people, frames, layout="body25", noise_px=1.0).frames, fps=30.0)
    out = tmp_path / "out"
    out.mkdir()
    cmd = [sys.executable, "-m", "wtrack.cli", "track", "--keypoints", str(tmp_path / "kp.npz"), "--size", "1280x720",
           "--out", str(out / "r.json"), "--usd", str(out / "r.usda"), "--bvh", str(out / "bvh")]  # fmt: skip
    if when == "offline":
        cmd.append("--offline")
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    marker = {"tracking": "/900 frames", "export": f"{frames}/{frames} frames", "offline": "refining offline ["}[when]
    for line in proc.stderr:
        if marker in line and ("tracking [" in line or when == "offline"):
            break
    if when == "tracking":
        time.sleep(0.3)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=180)
    assert proc.returncode in (130, 143), err
    doc = json.loads((out / "r.json").read_text())
    tracked = len(doc["frames"])
    assert 0 < tracked <= frames
    if when != "tracking":
        assert tracked == frames  # the signals came after the last frame: everything is written
    from pxr import Usd

    stage = Usd.Stage.Open(str(out / "r.usda"))
    assert stage.GetPrimAtPath("/World/Person_0") and stage.GetEndTimeCode() == doc["frames"][-1]["index"]
    bvh = sorted(p.name for p in (out / "bvh").iterdir())
    assert bvh == ["index.json", "person_0.bvh", "person_1.bvh"]
    for name in bvh[1:]:
        text = (out / "bvh" / name).read_text()
        assert text.startswith("HIERARCHY") and int(text.split("Frames: ")[1].split()[0]) > 0
    assert not [p for p in out.rglob("*") if p.name.startswith(".") or p.suffix == ".tmp"]


def test_ctrl_c_while_streaming_shuts_down_cleanly(tmp_path):
    """SIGINT while streaming to the live viewer (a page connected) and to VMC: the run stops, the outputs close,
    the summary says what was sent, no traceback, exit code 130."""
    pytest.importorskip("websockets")
    pytest.importorskip("pythonosc")
    from websockets.sync.client import connect

    people = [PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.5)), PersonSpec(1.8, (2.0, 6.0), (-2.0, 6.0), phase=1.0)]
    write_npz(tmp_path / "kp.npz", make_scene(people, 1500, layout="body25", noise_px=1.0).frames, fps=30.0)
    cmd = [sys.executable, "-m", "wtrack.cli", "track", "--keypoints", str(tmp_path / "kp.npz"), "--size", "1280x720",
           "--out", str(tmp_path / "r.json"), "--serve", "127.0.0.1:0", "--vmc", "127.0.0.1:39540"]  # fmt: skip
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    url = None
    for line in proc.stderr:
        if line.startswith("live viewer at "):
            url = line.split()[3]
        if "tracking [" in line and "/1500 frames" in line:
            break
    assert url is not None
    received = 0
    with connect(url.replace("http://", "ws://") + "stream", close_timeout=1) as ws:
        ws.recv(timeout=10)
        for _ in range(5):
            ws.recv(timeout=10)
            received += 1
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "live viewer:" in out and "VMC:" in out, (out, err)
    assert received == 5 and 0 < len(json.loads((tmp_path / "r.json").read_text())["frames"]) < 1500


@pytest.mark.parametrize("export", ["to_json", "to_usd", "to_gltf", "to_bvh"])
@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_inside_each_export_finishes_every_output(tmp_path, monkeypatch, export, signum):
    """SIGINT or SIGTERM arriving inside one particular export (JSON, USD, glTF, BVH) waits for the whole set:
    every output complete and valid, no temporary file, and the run reports the signal."""
    import wtrack.pipeline as pipeline
    from wtrack import Tracker, TrackerConfig

    people = [PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.5)), PersonSpec(1.8, (2.0, 6.0), (-2.0, 6.0), phase=1.0)]
    scene = make_scene(people, 30, layout="body25", noise_px=1.0)
    real = getattr(pipeline, export)

    def interrupted(*args, **kw):
        os.kill(os.getpid(), signum)  # mid-export: deferred until the set is written
        time.sleep(0.02)
        return real(*args, **kw)

    monkeypatch.setattr(pipeline, export, interrupted)
    out = tmp_path / "out"
    outputs = pipeline.Outputs(json=out / "r.json", usd=out / "r.usda", gltf=out / "r.glb", bvh=out / "bvh")
    tracker = Tracker(scene.camera, TrackerConfig(), layout="body25")
    summary, _ = pipeline.run(tracker, ((d, None, None) for d in scene.frames), 30.0, outputs, progress=False,
                              spool=True)  # fmt: skip
    assert summary.interrupted and summary.signal == signum
    assert len(json.loads((out / "r.json").read_text())["frames"]) == 30
    from pxr import Usd

    assert Usd.Stage.Open(str(out / "r.usda")).GetPrimAtPath("/World/Person_0")
    assert (out / "r.glb").read_bytes()[:4] == b"glTF"
    assert sorted(p.name for p in (out / "bvh").iterdir()) == ["index.json", "person_0.bvh", "person_1.bvh"]
    for p in (out / "bvh").glob("*.bvh"):  # a whole BVH: as many motion rows as it announces
        head, motion = p.read_text().split("MOTION\n")
        lines = motion.strip().splitlines()
        assert head.startswith("HIERARCHY") and int(lines[0].split()[1]) == len(lines) - 2
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]
