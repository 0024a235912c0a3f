"""Inputs (keypoint readers, camera files, frames, the ONNX detector), the CLI end to end, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from wtrack.cli import main
from wtrack.io.detector import PoseDetector, letterbox, nms
from wtrack.io.keypoints import open_keypoints, read_npz, write_npz
from wtrack.synth import PersonSpec, make_scene

from .conftest import shared_path
from .onnx_models import not_a_pose_model, person_keypoints, rtmo_model, yolo_pose_model

pytest.importorskip("onnx", reason="the tiny test models are built with onnx (pip install -e '.[test]')")


@pytest.fixture(scope="module")
def scene():
    persons = [
        PersonSpec(1.70, (-1.5, 5.0), (1.5, 5.3), motion="walk"),
        PersonSpec(1.80, (1.2, 4.5), (1.2, 4.5), motion="stand", facing=-np.pi / 2),
    ]
    return make_scene(persons, 20, layout="body25", noise_px=1.0, seed=21)


def write_openpose(folder, scene, layout="body25", start=0):
    folder.mkdir(parents=True, exist_ok=True)
    for n, det in enumerate(scene.frames):
        people = []
        for kp, c in zip(det.keypoints, det.confidence, strict=True):
            if layout == "coco18":  # BODY_25 minus mid-hip and the feet
                sel = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18]
                kp, c = kp[sel], c[sel]
            flat = np.concatenate([kp, c[:, None]], axis=1).reshape(-1).tolist()
            people.append({"person_id": [-1], "pose_keypoints_2d": flat})
        (folder / f"clip_{start + n:012d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    return folder


def test_openpose_reader_orders_frames_and_detects_layout(tmp_path, scene):
    """An OpenPose folder reads back in file-number order with its layout (BODY_25 and COCO-18)."""
    folder = write_openpose(tmp_path / "op", scene, start=100)
    (folder / "clip_000000000099_keypoints.json").write_text(json.dumps({"people": []}))
    seq = open_keypoints(folder)
    assert seq.layout == "body25"
    assert [d.index for d in seq][:3] == [99, 100, 101]
    assert len(seq.frames[0]) == 0 and len(seq.frames[1]) == 2
    np.testing.assert_allclose(seq.frames[1].keypoints, scene.frames[0].keypoints, atol=1e-9)
    seq18 = open_keypoints(write_openpose(tmp_path / "op18", scene, layout="coco18"))
    assert seq18.layout == "coco18" and seq18.frames[0].keypoints.shape[1:] == (18, 2)


def test_coco_results_reader(tmp_path):
    """COCO results map image_id to frames, with scores and 17 keypoints."""
    kp = person_keypoints(300, 200, 150)
    flat = np.concatenate([kp, np.full((17, 1), 0.8)], 1).reshape(-1).tolist()
    rows = [{"image_id": 7, "category_id": 1, "keypoints": flat, "score": 0.9},
            {"image_id": 3, "category_id": 1, "keypoints": flat, "score": 0.7},
            {"image_id": 7, "category_id": 1, "keypoints": flat, "score": 0.6}]  # fmt: skip
    p = tmp_path / "res.json"
    p.write_text(json.dumps(rows))
    seq = open_keypoints(p)
    assert seq.layout == "coco17" and [d.index for d in seq] == [3, 7]
    assert len(seq.frames[1]) == 2 and seq.frames[1].score.tolist() == [0.9, 0.6]
    np.testing.assert_allclose(seq.frames[0].keypoints[0], kp)


def test_npz_round_trip(tmp_path, scene):
    """The project's NPZ keeps frame numbers, keypoints, confidences, layout and fps."""
    p = write_npz(tmp_path / "k.npz", scene.frames, fps=25.0)
    seq = read_npz(p)
    assert seq.layout == "body25" and seq.fps == 25.0 and len(seq) == len(scene.frames)
    for a, b in zip(seq, scene.frames, strict=True):
        assert a.index == b.index
        np.testing.assert_allclose(a.keypoints, b.keypoints, atol=1e-3)
        np.testing.assert_allclose(a.confidence, b.confidence, atol=1e-6)


def test_letterbox_and_nms():
    """Letterboxing keeps the aspect ratio with centred padding; NMS drops overlapping weaker boxes."""
    img = np.zeros((96, 128, 3), np.uint8)
    out, s, (dx, dy) = letterbox(img, (64, 64))
    assert out.shape == (64, 64, 3) and s == 0.5 and (dx, dy) == (0, 8)
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [50, 50, 60, 60]], float)
    assert nms(boxes, np.array([0.9, 0.8, 0.7]), 0.5).tolist() == [0, 2]


@pytest.mark.parametrize("kind", ["yolo", "yolo_transposed", "rtmo"])
def test_detector_decodes_both_layouts(tmp_path, kind):
    """Tiny ONNX models in the YOLO-pose and RTMO layouts decode to the right persons in frame pixels."""
    persons = [(20.0, 30.0, 30.0, 0.9), (45.0, 32.0, 24.0, 0.6)]
    path = tmp_path / f"{kind}.onnx"
    if kind == "rtmo":
        rtmo_model(path, persons)
    else:
        yolo_pose_model(path, persons, transpose=kind == "yolo_transposed")
    det = PoseDetector(path)
    assert det.kind == ("rtmo" if kind == "rtmo" else "yolo")
    frame = np.zeros((96, 128, 3), np.uint8)  # letterboxed by 0.5 with 8 px of padding on top
    d = det(frame, index=4)
    assert d.layout == "coco17" and d.index == 4 and len(d) == 2  # the duplicate is suppressed
    np.testing.assert_allclose(d.score, [0.9, 0.6], atol=1e-6)
    want = (person_keypoints(20.0, 30.0, 30.0) - [0, 8]) / 0.5
    np.testing.assert_allclose(d.keypoints[0], want, atol=1e-3)
    assert np.all(d.confidence > 0.7)


def test_detector_input_is_the_models_blob(tmp_path):
    """The letterboxed frame goes in as the model expects: RGB / 255, NCHW float32 (YOLO), BGR 0-255 (RTMO)."""
    rng = np.random.default_rng(1)
    frame = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    boxed, _, _ = letterbox(frame, (64, 64))
    yolo_pose_model(tmp_path / "y.onnx", [(20.0, 30.0, 30.0, 0.9)])
    rtmo_model(tmp_path / "r.onnx", [(20.0, 30.0, 30.0, 0.9)])
    x, s, off = PoseDetector(tmp_path / "y.onnx").preprocess(frame)
    want = boxed[..., ::-1].astype(np.float32).transpose(2, 0, 1)[None] / 255.0
    assert x.dtype == np.float32 and x.shape == want.shape and s == 0.5 and off == (0, 8)
    np.testing.assert_allclose(x, want, atol=1e-7)
    x, _, _ = PoseDetector(tmp_path / "r.onnx").preprocess(frame)
    np.testing.assert_array_equal(x, boxed.astype(np.float32).transpose(2, 0, 1)[None])


def test_detector_asked_for_cuda_without_it_says_so_and_runs(tmp_path, capsys):
    """``device="cuda"`` with an onnxruntime that has no CUDA provider: one line on stderr, detection on the CPU."""
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has the CUDA provider")
    yolo_pose_model(tmp_path / "y.onnx", [(20.0, 30.0, 30.0, 0.9)])
    det = PoseDetector(tmp_path / "y.onnx", device="cuda")
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no CUDA provider" in err[0] and "onnxruntime-gpu" in err[0]
    assert det.providers == ["CPUExecutionProvider"]
    assert len(det(np.zeros((96, 128, 3), np.uint8))) == 1


def test_real_model_finds_people_in_the_street_video():
    """The real YOLO11n-pose model finds ≥ 4 persons with 17 keypoints in frame 100 of the street video."""
    model = shared_path("models/yolo11n_pose/yolo11n-pose.onnx")
    video = shared_path("data/video/openpose_example/video.avi")
    cap = cv2.VideoCapture(str(video))
    cap.set(cv2.CAP_PROP_POS_FRAMES, 100)
    ok, img = cap.read()
    assert ok
    d = PoseDetector(model)(img, index=100)
    assert len(d) >= 4 and d.keypoints.shape[1:] == (17, 2)
    assert np.all((d.keypoints[..., 0] > -5) & (d.keypoints[..., 0] < 1285))


def _result(path):
    doc = json.loads(path.read_text())
    assert doc["format"] == "wtrack.tracks/1"
    return doc


def test_cli_track_keypoint_folder(tmp_path, scene, capsys):
    """``wtrack track --keypoints`` on an OpenPose folder writes a valid result JSON, USD and BVH."""
    folder = write_openpose(tmp_path / "op", scene)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    out = tmp_path / "r.json"
    rc = main(["track", "--keypoints", str(folder), "--camera", str(cam), "--fps", "30", "--out", str(out),
               "--usd", str(tmp_path / "o.usdc"), "--bvh", str(tmp_path / "bvh"), "--quiet"])  # fmt: skip
    assert rc == 0
    doc = _result(out)
    assert [f["index"] for f in doc["frames"]] == list(range(20))
    assert {p["id"] for f in doc["frames"] for p in f["persons"]} == {0, 1}
    assert (tmp_path / "o.usdc").is_file() and len(list((tmp_path / "bvh").glob("*.bvh"))) == 2
    text = capsys.readouterr().out
    assert "frames: 20" in text and "fitting:" in text and "2 track ids" in text


def test_cli_track_video_with_model(tmp_path, capsys):
    """``wtrack track VIDEO --model`` on a short video written with OpenCV gives a valid result JSON."""
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (128, 96))
    for i in range(6):
        w.write(np.full((96, 128, 3), 40 + i, np.uint8))
    w.release()
    model = yolo_pose_model(tmp_path / "m.onnx", [(32.0, 32.0, 40.0, 0.9)])
    out = tmp_path / "r.json"
    rc = main(["track", str(video), "--model", str(model), "--fov", "60", "--height", "1.7", "--out", str(out),
               "--preview", str(tmp_path / "p.mp4"), "--quiet"])  # fmt: skip
    assert rc == 0
    doc = _result(out)
    assert doc["fps"] == 25.0 and len(doc["frames"]) == 6
    # One person, reported once confirmed (the first frames of a track are tentative).
    assert [len(f["persons"]) for f in doc["frames"]] == [0, 0, 1, 1, 1, 1]
    assert (tmp_path / "p.mp4").stat().st_size > 0
    assert "detection:" in capsys.readouterr().out


def test_cli_demo(tmp_path, capsys):
    """``wtrack demo`` writes USD, JSON and a preview and prints its accuracy against its own truth."""
    rc = main(["demo", "--out-dir", str(tmp_path), "--length", "90", "--quiet"])
    assert rc == 0
    for name in ("demo.usda", "demo.json", "demo_preview.mp4"):
        assert (tmp_path / name).stat().st_size > 0
    text = capsys.readouterr().out
    assert "MPJPE" in text and "identity" in text and "coverage" in text
    # The same selection options as track and batch.
    sel = tmp_path / "sel"
    assert main(["demo", "--out-dir", str(sel), "--length", "60", "--ids", "0,1", "--frames", "10:40",
                 "--no-preview", "--quiet"]) == 0  # fmt: skip
    doc = _result(sel / "demo.json")
    assert [f["index"] for f in doc["frames"]] == list(range(10, 40))
    assert {p["id"] for f in doc["frames"] for p in f["persons"]} == {0, 1}
    capsys.readouterr()
    assert main(["demo", "--frames", "90", "--quiet"]) == 2
    assert "--length 90" in capsys.readouterr().err


def test_models_download_with_checksum(tmp_path, monkeypatch, capsys):
    """``wtrack models download`` fetches a file:// URL into the cache and checks its SHA-256."""
    import hashlib

    monkeypatch.setenv("WTRACK_CACHE", str(tmp_path / "cache"))
    src = tmp_path / "pose.onnx"
    src.write_bytes(b"not really a model" * 100)
    digest = hashlib.sha256(src.read_bytes()).hexdigest()
    assert main(["models", "download", src.as_uri(), "--sha256", digest]) == 0
    cached = tmp_path / "cache" / "models" / "pose.onnx"
    assert cached.read_bytes() == src.read_bytes()
    assert main(["models", "download", src.as_uri(), "--sha256", "0" * 64, "--name", "bad.onnx"]) == 2
    assert not (tmp_path / "cache" / "models" / "bad.onnx").exists()
    assert "SHA-256 mismatch" in capsys.readouterr().err
    assert main(["models"]) == 0
    assert "AGPL-3.0" in capsys.readouterr().out


def _bad_cases(tmp_path, scene):
    folder = write_openpose(tmp_path / "op", scene)
    bad_json = tmp_path / "badjson"
    bad_json.mkdir()
    (bad_json / "a_000000000000_keypoints.json").write_text("{ nope")
    wrong_count = tmp_path / "wrong"
    wrong_count.mkdir()
    (wrong_count / "a_000000000000_keypoints.json").write_text(
        json.dumps({"people": [{"pose_keypoints_2d": [1.0, 2.0, 0.5] * 20}]})
    )
    not_video = tmp_path / "nv.mp4"
    not_video.write_bytes(b"garbage" * 50)
    not_pose = not_a_pose_model(tmp_path / "np.onnx")
    cam_missing = tmp_path / "c1.json"
    cam_missing.write_text(json.dumps({"fx": 1000, "cx": 640, "cy": 360}))
    cam_fx = tmp_path / "c2.json"
    cam_fx.write_text(json.dumps({"fx": -5, "fy": 1000, "cx": 640, "cy": 360}))
    cam_r = tmp_path / "c3.json"
    cam_r.write_text(json.dumps({"fx": 1000, "fy": 1000, "cx": 640, "cy": 360, "R": [[1, 0, 0], [0, 2, 0], [0, 0, 1]],
                                 "t": [0, 0, 0]}))  # fmt: skip
    video = tmp_path / "ok.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 64))
    w.write(np.zeros((64, 64, 3), np.uint8))
    w.release()
    kp = ["track", "--keypoints"]
    return {
        "missing_path": (kp + [str(tmp_path / "nope")], "no such file"),
        "malformed_json": (kp + [str(bad_json)], "not valid JSON"),
        "wrong_keypoint_count": (kp + [str(wrong_count)], "20 keypoints"),
        "video_cannot_open": (
            ["track", str(not_video), "--model", str(yolo_pose_model(tmp_path / "y.onnx", [(32, 32, 30, 0.9)]))],
            "cannot open or decode",
        ),  # fmt: skip
        "not_a_pose_model": (["track", str(video), "--model", str(not_pose)], "not a supported pose model"),
        "camera_missing_fields": (kp + [str(folder), "--camera", str(cam_missing)], "missing field(s) fy"),
        "camera_fx": (kp + [str(folder), "--camera", str(cam_fx)], "fx and fy must be focal lengths"),
        "camera_R": (kp + [str(folder), "--camera", str(cam_r)], "R is not a rotation"),
        "unwritable_output": (kp + [str(folder), "--out", str(tmp_path / "ok.avi" / "x.json")], "cannot write"),
        "no_model": (["track", str(video)], "need --model"),
        "bad_usd_extension": (kp + [str(folder), "--usd", str(tmp_path / "o.fbx")], ".usda"),
    }


@pytest.mark.parametrize(
    "case",
    ["missing_path", "malformed_json", "wrong_keypoint_count", "video_cannot_open", "not_a_pose_model",
     "camera_missing_fields", "camera_fx", "camera_R", "unwritable_output", "no_model", "bad_usd_extension"],
)  # fmt: skip
def test_bad_input_is_one_line_and_exit_2(tmp_path, scene, capsys, case):
    """Bad input: exit code 2, one line on stderr, and no output file left behind."""
    args, words = _bad_cases(tmp_path, scene)[case]
    out = tmp_path / "result.json"
    rc = main(args + ["--out", str(out), "--quiet"] if "--out" not in args else args + ["--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    errors = [e for e in err if e.startswith("wtrack: error:")]
    assert len(errors) == 1 and words in errors[0], err
    assert "Traceback" not in "\n".join(err)
    assert not out.exists()
    assert not list(tmp_path.glob(".result.*"))


def test_cli_batch_matches_track(tmp_path, scene):
    """``wtrack batch`` over several inputs writes one result per input, equal to ``wtrack track`` on each."""
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    a = write_npz(tmp_path / "a.npz", scene.frames)
    b = write_npz(tmp_path / "b.npz", scene.frames[5:])
    assert main(["batch", str(a), str(b), "--camera", str(cam), "--fps", "30", "--out-dir", str(tmp_path / "out")]) == 0
    assert main(["track", "--keypoints", str(b), "--camera", str(cam), "--fps", "30", "--out",
                 str(tmp_path / "b_single.json"), "--quiet"]) == 0  # fmt: skip
    batch_b = _result(tmp_path / "out" / "b.json")
    single = _result(tmp_path / "b_single.json")
    assert [f["index"] for f in batch_b["frames"]] == [f["index"] for f in single["frames"]]
    for fb, fs in zip(batch_b["frames"], single["frames"], strict=True):
        assert [p["id"] for p in fb["persons"]] == [p["id"] for p in fs["persons"]]
        for pb, ps in zip(fb["persons"], fs["persons"], strict=True):
            np.testing.assert_allclose(pb["joints_cam"], ps["joints_cam"], atol=1e-4)
    assert len(_result(tmp_path / "out" / "a.json")["frames"]) == 20


def test_real_street_video_end_to_end(tmp_path):
    """The real street video through the real model: several people tracked, each keeping its id frame to frame."""
    model = shared_path("models/yolo11n_pose/yolo11n-pose.onnx")
    video = shared_path("data/video/openpose_example/video.avi")
    out = tmp_path / "street.json"
    assert main(["track", str(video), "--model", str(model), "--fov", "60", "--max-frames", "12", "--out", str(out),
                 "--quiet"]) == 0  # fmt: skip
    doc = _result(out)
    assert len(doc["frames"]) == 12
    tracked = [[p["id"] for p in f["persons"] if p["status"] != "lost"] for f in doc["frames"]]
    assert min(len(t) for t in tracked[2:]) >= 3
    # People walk slowly at 50 fps: nearly every id seen in frame 6 is still there in frame 11.
    assert len(set(tracked[6]) & set(tracked[11])) >= len(tracked[6]) - 1
    for f in doc["frames"]:
        for p in f["persons"]:
            assert np.all(np.isfinite(p["joints_cam"])) and 1.0 < p["joints_cam"][0][2] < 60.0


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, 1e308])
def test_non_finite_and_absurd_keypoints_are_missing(tmp_path, value):
    """NaN (a missing keypoint), ±inf and 1e308 in keypoint input are treated as missing: exit 0, strict JSON (no
    NaN or Infinity), the person still tracked by one id."""
    scene = make_scene([PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.0))], 20, layout="body25", noise_px=1.0)
    for d in scene.frames[5:9]:
        d.keypoints[0, 3] = value
        d.keypoints[0, 7, 1] = value
    write_npz(tmp_path / "kp.npz", scene.frames, fps=30.0)
    out = tmp_path / "r.json"
    assert main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--out", str(out), "--quiet"]) == 0

    def refuse(constant):
        raise ValueError(f"non-standard JSON constant {constant}")

    doc = json.loads(out.read_text(), parse_constant=refuse)
    assert len(doc["tracks"]) == 1 and len(doc["frames"]) == 20


def test_no_cuda_warning_on_a_machine_without_a_driver():
    """Importing wtrack and starting Warp prints no "Could not find or load the NVIDIA CUDA driver" line (where a
    driver exists, Warp's messages are left alone)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", "import wtrack, warp; warp.init()"], capture_output=True, text=True)
    assert out.returncode == 0 and "CUDA driver" not in out.stderr


def test_every_option_has_help_text():
    """Every option of every command says what it does in --help."""
    from wtrack.cli import options_without_help

    assert options_without_help() == []


def test_first_run_says_kernels_are_compiling(tmp_path):
    """A run that finds no compiled wtrack kernels in Warp's cache says it is compiling them (the first run sits
    silent otherwise)."""
    from wtrack.pipeline import kernels_cached

    assert not kernels_cached(tmp_path)
    (tmp_path / "wp_wtrack.kernels.fk_0123abc").mkdir()
    assert kernels_cached(tmp_path)


def test_cli_track_offline_refines_the_exports(tmp_path, scene, capsys):
    """``wtrack track --offline`` writes the same frames and tracks as online, with refined (smoother) joints and
    one set of bone lengths per person, and reports the refinement's time."""
    npz = write_npz(tmp_path / "kp.npz", scene.frames)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    common = ["track", "--keypoints", str(npz), "--camera", str(cam), "--fps", "30", "--quiet"]
    assert main([*common, "--out", str(tmp_path / "on.json")]) == 0
    capsys.readouterr()
    assert main([*common, "--offline", "--out", str(tmp_path / "off.json")]) == 0
    assert "offline refinement:" in capsys.readouterr().out
    on, off = _result(tmp_path / "on.json"), _result(tmp_path / "off.json")
    assert off["summary"]["offline_ms"] > 0

    def ids(doc):
        return [[p["id"] for p in f["persons"]] for f in doc["frames"]]

    assert ids(on) == ids(off)

    def jitter(doc, pid):
        j = np.array([p["joints_cam"] for f in doc["frames"] for p in f["persons"] if p["id"] == pid])
        return np.linalg.norm(j[2:] - 2 * j[1:-1] + j[:-2], axis=-1).mean()

    for pid in (0, 1):
        assert jitter(off, pid) < 0.8 * jitter(on, pid)


def test_cli_set_changes_tracker_settings_and_help_config_lists_them(tmp_path, scene, capsys):
    """``--set key=value`` reaches the tracker (validated, one-line errors); ``--help-config`` lists every setting."""
    from wtrack.config import TrackerConfig

    with pytest.raises(SystemExit) as e:
        main(["track", "--help-config"])
    assert e.value.code == 0
    listed = capsys.readouterr().out
    for name in TrackerConfig.field_names():
        assert f"  {name} (" in listed
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    # max_age=0 deletes a track the first frame it is unmatched: a person dropped for one frame gets a new id.
    frames = list(scene.frames)
    frames[8] = type(frames[8])(frames[8].keypoints[:1], frames[8].confidence[:1], frames[8].layout, index=8)
    gappy = write_npz(tmp_path / "gap.npz", frames)
    common = [
        "track",
        "--keypoints",
        str(gappy),
        "--camera",
        str(cam),
        "--fps",
        "30",
        "--quiet",
        "--min-track-frames",
        "1",
    ]
    assert main([*common, "--out", str(tmp_path / "a.json")]) == 0
    assert main([*common, "--set", "max_age=0", "--set", "reid_frames=0", "--out", str(tmp_path / "b.json")]) == 0
    ids_a = {p["id"] for f in _result(tmp_path / "a.json")["frames"] for p in f["persons"]}
    ids_b = {p["id"] for f in _result(tmp_path / "b.json")["frames"] for p in f["persons"]}
    assert len(ids_b) > len(ids_a)
    capsys.readouterr()
    cases = ((["--set", "max_age=x"], "expected an integer"), (["--set", "nope=1"], "no such tracker setting"),
             (["--set", "alpha=2"], "invalid alpha"), (["--set", "max_age"], "expected key=value"))  # fmt: skip
    for bad, says in cases:
        assert main([*common, *bad, "--out", str(tmp_path / "c.json")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and says in err[0], err
    assert not (tmp_path / "c.json").exists()


def test_export_selection_on_track_and_batch(tmp_path, scene):
    """--ids, --frames and --min-track-frames restrict the JSON, USD and BVH of ``wtrack track`` and ``wtrack
    batch``; batch writes USD and BVH too; a BVH folder's index.json tells where each file starts."""
    from pxr import Usd, UsdSkel

    npz = write_npz(tmp_path / "kp.npz", scene.frames)
    cam = tmp_path / "cam.json"
    cam.write_text(json.dumps(scene.camera.to_dict()))
    common = ["--camera", str(cam), "--fps", "30", "--quiet"]
    assert main(["track", "--keypoints", str(npz), *common, "--out", str(tmp_path / "all.json")]) == 0
    ids = sorted({p["id"] for f in _result(tmp_path / "all.json")["frames"] for p in f["persons"]})
    assert len(ids) == 2
    keep = ids[1]
    assert main(["track", "--keypoints", str(npz), *common, "--ids", str(keep), "--frames", "5:15",
                 "--out", str(tmp_path / "sel.json"), "--usd", str(tmp_path / "sel.usda"),
                 "--bvh", str(tmp_path / "bvh"), "--gltf", str(tmp_path / "sel.glb")]) == 0  # fmt: skip
    doc = _result(tmp_path / "sel.json")
    import pygltflib

    glb = pygltflib.GLTF2().load_binary(str(tmp_path / "sel.glb"))
    assert [a.name for a in glb.animations] == [f"Person_{keep}"]
    assert [f["index"] for f in doc["frames"]] == list(range(5, 15))
    assert {p["id"] for f in doc["frames"] for p in f["persons"]} == {keep}
    stage = Usd.Stage.Open(str(tmp_path / "sel.usda"))
    assert len([p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]) == 1
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (5, 14)
    index = json.loads((tmp_path / "bvh" / "index.json").read_text())
    on_disk = [p.name for p in (tmp_path / "bvh").glob("*.bvh")]
    assert [e["file"] for e in index["files"]] == [f"person_{keep}.bvh"] == on_disk
    assert index["files"][0]["first_frame"] == 5 and index["files"][0]["frames"] == 10
    # batch: the same selection, and every format
    out = tmp_path / "batch"
    assert main(["batch", str(npz), *common[:-1], "--out-dir", str(out), "--formats", "json,usd,gltf,bvh",
                 "--ids", str(keep), "--frames", "5:15"]) == 0  # fmt: skip
    bdoc = _result(out / "kp.json")
    assert [f["index"] for f in bdoc["frames"]] == list(range(5, 15))
    assert {p["id"] for f in bdoc["frames"] for p in f["persons"]} == {keep}
    assert (out / "kp.glb").is_file()
    assert (out / "kp.usda").is_file() and [p.name for p in (out / "kp_bvh").glob("*.bvh")] == [f"person_{keep}.bvh"]
    for bad in (["--ids", "a,b"], ["--frames", "9:3"], ["--frames", "x"], ["--min-track-frames", "-1"]):
        assert main(["track", "--keypoints", str(npz), *common, *bad, "--out", str(tmp_path / "x.json")]) == 2
    assert main(["batch", str(npz), *common[:-1], "--out-dir", str(out), "--formats", "obj"]) == 2
    assert main(["track", "--keypoints", str(npz), *common, "--gltf", str(tmp_path / "x.gltf")]) == 2


def test_street_video_glb_validates_and_reads_back(tmp_path):
    """The whole street video through the real model to GLB: the Khronos validator reports no errors or warnings,
    and the GLB's joints (read back node by node) are the result JSON's at three frames, within 1 mm."""
    pytest.importorskip("pygltflib")
    from tests.gltf_tools import GLB, validate, validator_dir

    model = shared_path("models/yolo11n_pose/yolo11n-pose.onnx")
    video = shared_path("data/video/openpose_example/video.avi")
    out, glb_path = tmp_path / "street.json", tmp_path / "street.glb"
    assert main(["track", str(video), "--model", str(model), "--fov", "60", "--out", str(out), "--gltf",
                 str(glb_path), "--quiet"]) == 0  # fmt: skip
    doc = _result(out)
    glb = GLB(glb_path)
    to_gltf_axes = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    first = doc["frames"][0]["index"]
    checked = 0
    for f in (doc["frames"][20], doc["frames"][100], doc["frames"][180]):
        for p in f["persons"]:
            if p["status"] == "lost":  # hidden in the GLB (scaled to nothing): no invented motion is shown
                continue
            nodes = [glb.node_index(f"{p['id']}:{n}") for n in doc["joint_names"]]
            t = (f["index"] - first) / doc["fps"]
            got = np.stack([glb.world(n, t)[:3, 3] for n in nodes]) @ to_gltf_axes
            np.testing.assert_allclose(got, p["joints_world"], atol=1e-3)
            checked += 1
    assert checked >= 6
    tool = validator_dir()
    if tool is None:
        pytest.skip("no Node/npm or the gltf-validator package could not be installed")
    report = validate(glb_path, tool)
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"][:10]


def test_progress_on_a_terminal_and_in_a_log(monkeypatch):
    """On a terminal the progress is tqdm's bar (rate and ETA); in a log, one plain line per 10% with rate and ETA."""
    import io

    from wtrack.pipeline import Progress

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    term = Terminal()
    monkeypatch.setattr("sys.stderr", term)
    bar = Progress(200, label="tracking")
    for k in range(1, 201):
        bar.update(k, 3)
    bar.close()
    text = term.getvalue()
    assert "tracking" in text and "200/200" in text and "frame/s" in text and "3 persons" in text and "\r" in text
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    bar = Progress(200, label="tracking")
    for k in range(1, 201):
        bar.update(k, 3)
    bar.close()
    lines = log.getvalue().splitlines()
    assert 10 <= len(lines) <= 11 and all(line.startswith("tracking [") for line in lines)
    assert "ETA" in lines[5] and "frames/s" in lines[5] and lines[-1].startswith("tracking [" + "#" * 30 + "] 200/200")


def test_height_option_forms(tmp_path, scene, capsys):
    """--height takes a stature for everyone, ID:M per track id, or both; anything else is one line, exit 2."""
    from wtrack.cli import _parse_heights

    assert _parse_heights("1.7") == (1.7, None)
    assert _parse_heights("0:1.62,3:1.85") == (None, "0:1.62,3:1.85")
    assert _parse_heights("1.70, 3:1.85") == (1.7, "3:1.85")
    npz = write_npz(tmp_path / "kp.npz", scene.frames)
    for bad in ("x:1.7", "0:9", "1.7,1.8", "0:1.7:2", "tall", "inf"):
        assert main(["track", "--keypoints", str(npz), "--size", "1280x720", "--height", bad, "--quiet",
                     "--out", str(tmp_path / "r.json")]) == 2, bad  # fmt: skip
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--height" in err, err
    out = tmp_path / "ok.json"
    assert main(["track", "--keypoints", str(npz), "--size", "1280x720", "--height", "0:1.60", "--quiet",
                 "--out", str(out)]) == 0  # fmt: skip
    heights = {t["id"]: t["height"] for t in _result(out)["tracks"]}
    assert abs(heights[0] - 1.60) < 0.005


def test_demo_writes_into_a_new_temporary_folder(tmp_path, monkeypatch, capsys):
    """Without --out-dir the demo writes into a new temporary folder and says where, never the current one."""
    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--length", "8", "--no-preview", "--quiet"]) == 0
    assert list(tmp_path.iterdir()) == []
    out = capsys.readouterr().out
    where = next(line.split(" ", 2)[2] for line in out.splitlines() if line.startswith("wrote JSON "))
    assert "wtrack_demo_" in where and Path(where).is_file()


def test_kernel_cache_detection(tmp_path):
    """The "compiling the kernels (first run only)" notice shows exactly when the cache lacks wtrack's kernels."""
    from wtrack.pipeline import kernels_cached

    assert not kernels_cached(tmp_path)
    (tmp_path / "wp_wtrack.kernels.fk_0123").mkdir()
    assert kernels_cached(tmp_path)


def test_pipelined_stages_give_the_sequential_result(tmp_path, capsys):
    """--pipeline (decode and detect in threads) tracks the same frames to the same result as one stage after the
    other (the default with a CPU detector), and the summary says each stage's share and whether they overlapped."""
    model = yolo_pose_model(tmp_path / "y.onnx", [(32, 32, 30, 0.9), (90, 40, 30, 0.8)])
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (128, 96))
    for k in range(15):
        w.write(np.full((96, 128, 3), 8 * k, np.uint8))
    w.release()
    docs = []
    for extra in ([], ["--pipeline"]):
        out = tmp_path / f"r{len(docs)}.json"
        assert main(["track", str(video), "--model", str(model), "--fov", "60", "--out", str(out), "--quiet",
                     *extra]) == 0  # fmt: skip
        docs.append(_result(out))
        ends = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("end to end:")]
        assert len(ends) == 1 and "decode" in ends[0] and "detection" in ends[0] and "fitting" in ends[0]
        assert ("run beside fitting" in ends[0]) == bool(extra)
    assert [f["index"] for f in docs[0]["frames"]] == [f["index"] for f in docs[1]["frames"]] == list(range(15))
    for a, b in zip(docs[0]["frames"], docs[1]["frames"], strict=True):
        np.testing.assert_allclose([p["joints_cam"] for p in a["persons"]], [p["joints_cam"] for p in b["persons"]],
                                   atol=1e-6)  # fmt: skip


def test_pipelined_stage_errors_reach_the_caller(tmp_path):
    """An error in the detection thread is raised in the caller's thread, and the threads stop."""
    import threading

    from wtrack.io.stages import pipelined

    class Source:
        def __iter__(self):
            return iter((i, np.zeros((8, 8, 3), np.uint8)) for i in range(100))

    def detector(img, index):
        if index == 3:
            raise ValueError("frame 3: broken")
        return index

    got = []
    with pytest.raises(ValueError, match="frame 3: broken"):
        for det, *_ in pipelined(Source(), detector):
            got.append(det)
    assert got == [0, 1, 2]
    assert not [t for t in threading.enumerate() if t.name in ("wtrack-decode", "wtrack-detect")]
