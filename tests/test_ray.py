"""``wtrack batch --ray``: one Ray task per input on a local cluster (2 CPUs in CI)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wtrack.cli import main
from wtrack.io.keypoints import write_npz
from wtrack.synth import PersonSpec, make_scene

ray = pytest.importorskip("ray", reason='Ray is not installed (pip install -e ".[ray]")')


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module (starting one takes seconds)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


def _inputs(tmp_path, n=3):
    paths = []
    for k in range(n):
        people = [PersonSpec(1.6 + 0.1 * k, (-1.5, 5.0), (1.5, 5.0)),
                  PersonSpec(1.75, (1.0, 6.5), (1.0, 6.5), motion="stand", facing=-np.pi / 2)]  # fmt: skip
        scene = make_scene(people, 20, layout="body25", noise_px=1.0, seed=k)
        paths.append(str(write_npz(tmp_path / f"seq{k}.npz", scene.frames, fps=30.0)))
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    return paths, cam


def test_batch_on_ray_tracks_each_input_and_skips_complete_ones(local_ray, tmp_path, capsys):
    """Three inputs, one task each: each gets the same result JSON as ``wtrack track`` on it alone; progress shows
    inputs done / total; a rerun skips all three (their outputs are complete); a deleted output is made again."""
    paths, cam = _inputs(tmp_path)
    out = tmp_path / "out"
    argv = ["batch", *paths, "--out-dir", str(out), "--camera", str(cam), "--formats", "json,bvh", "--ray"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "3 inputs on Ray" in text and "3 done, 0 skipped (complete), 0 failed" in text
    assert {f"{k}/3" for k in (1, 2, 3)} <= {line.split()[0] for line in text.splitlines() if "/3 " in line}
    assert main(["track", "--keypoints", paths[1], "--camera", str(cam), "--out", str(tmp_path / "alone.json"),
                 "--quiet"]) == 0  # fmt: skip
    alone = json.loads((tmp_path / "alone.json").read_text())
    on_ray = json.loads((out / "seq1.json").read_text())
    assert [[p["id"] for p in f["persons"]] for f in on_ray["frames"]] == [[p["id"] for p in f["persons"]]
                                                                          for f in alone["frames"]]  # fmt: skip
    np.testing.assert_allclose(on_ray["frames"][10]["persons"][0]["joints_cam"],
                               alone["frames"][10]["persons"][0]["joints_cam"], atol=1e-5)  # fmt: skip
    assert all((out / f"seq{k}_bvh").is_dir() for k in range(3))
    assert main(argv) == 0
    assert "0 done, 3 skipped (complete), 0 failed" in capsys.readouterr().out
    (out / "seq2.json").unlink()
    assert main(argv) == 0
    assert "1 done, 2 skipped (complete), 0 failed" in capsys.readouterr().out


def test_a_failing_input_does_not_stop_the_others(local_ray, tmp_path, capsys):
    """A corrupt input fails with its one-line error; the others are written; the exit status says one failed."""
    paths, cam = _inputs(tmp_path, 2)
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"not an npz file")
    out = tmp_path / "out"
    rc = main(["batch", paths[0], str(bad), paths[1], "--out-dir", str(out), "--camera", str(cam), "--ray"])
    cap = capsys.readouterr()
    assert rc == 2
    assert "2 done, 0 skipped (complete), 1 failed" in cap.out
    assert "wtrack: error: broken:" in cap.err and "Traceback" not in cap.err + cap.out
    assert (out / "seq0.json").is_file() and (out / "seq1.json").is_file() and not (out / "broken.json").exists()


def test_ray_options_are_checked_before_starting(tmp_path, capsys):
    """A missing input or model, or a video without --model, is a one-line error before any cluster starts."""
    assert main(["batch", str(tmp_path / "nope.npz"), "--out-dir", str(tmp_path), "--ray"]) == 2
    assert "no such file" in capsys.readouterr().err
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    assert main(["batch", str(video), "--out-dir", str(tmp_path), "--ray"]) == 2
    assert "needs --model" in capsys.readouterr().err


def test_videos_on_ray_with_a_pose_model(local_ray, tmp_path, capsys):
    """Video inputs go through the pose model in their task (a tiny ONNX model that finds one person): one result
    per video, and the model's path is checked up front."""
    import cv2

    from .onnx_models import yolo_pose_model

    model = yolo_pose_model(tmp_path / "m.onnx", [(32.0, 32.0, 40.0, 0.9)])
    videos = []
    for k in range(2):
        v = tmp_path / f"clip{k}.avi"
        w = cv2.VideoWriter(str(v), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (128, 96))
        for i in range(6):
            w.write(np.full((96, 128, 3), 40 + i + k, np.uint8))
        w.release()
        videos.append(str(v))
    out = tmp_path / "out"
    rc = main(["batch", *videos, "--model", str(model), "--fov", "60", "--height", "1.7", "--out-dir", str(out),
               "--ray"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    for k in range(2):
        doc = json.loads((out / f"clip{k}.json").read_text())
        assert doc["fps"] == 25.0 and len(doc["frames"]) == 6 and len(doc["tracks"]) == 1
