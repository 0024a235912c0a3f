"""Fuzz: a few hundred mutated inputs through every reader and the CLI: each run ends with exit 0 or a one-line
error naming its file (exit 2), never a traceback."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from wtrack.cli import main
from wtrack.io.keypoints import write_npz
from wtrack.synth import PersonSpec, make_scene

from .fuzz_inputs import json_mutants, npz_mutants

CASES = 100  # per input kind


@pytest.fixture(scope="module")
def scene():
    return make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0))], 3, layout="body25", noise_px=1.0, seed=1)


def _run(args, capsys) -> tuple[int, str]:
    rc = main(args + ["--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, (err[-1] if err else "")


FAILURES: list[str] = []


def _check(rc: int, last: str, name: str) -> None:
    """A clean exit: 0, or 2 with a one-line error naming the file (or the option)."""
    ok = rc == 0 or (rc == 2 and last.startswith("wtrack: error: ") and (name in last or "--" in last))
    if not ok:
        FAILURES.append(f"{name}: rc {rc}: {last[:200]}")


@pytest.fixture(autouse=True)
def _report():
    FAILURES.clear()
    yield
    assert not FAILURES, "\n".join(FAILURES)


def _openpose_doc(det):
    people = [{"person_id": [-1], "pose_keypoints_2d": np.concatenate([det.keypoints[i], det.confidence[i][:, None]],
                                                                     1).ravel().round(2).tolist()}
              for i in range(len(det))]  # fmt: skip
    return {"version": 1.3, "people": people}


def test_fuzz_openpose_folders(scene, tmp_path, capsys):
    """Mutated OpenPose frame files: clean exits only."""
    for i, text in enumerate(json_mutants(_openpose_doc(scene.frames[1]), CASES, seed=1)):
        d = tmp_path / f"op{i}"
        d.mkdir()
        for f, det in enumerate(scene.frames):
            body = text if f == 1 else json.dumps(_openpose_doc(det))
            (d / f"clip_{f:012d}_keypoints.json").write_text(body)
        rc, last = _run(["track", "--keypoints", str(d), "--out", str(tmp_path / f"op{i}.json")], capsys)
        _check(rc, last, d.name)


def test_fuzz_coco_results(scene, tmp_path, capsys):
    """Mutated COCO results files: clean exits only."""
    from wtrack.synth import make_scene as ms

    sc = ms([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0))], 3, layout="coco17", noise_px=1.0, seed=1)
    doc = [{"image_id": f, "category_id": 1, "score": 0.9,
            "keypoints": np.concatenate([d.keypoints[0], d.confidence[0][:, None]], 1).ravel().round(2).tolist()}
           for f, d in enumerate(sc.frames)]  # fmt: skip
    for i, text in enumerate(json_mutants(doc, CASES, seed=2)):
        p = tmp_path / f"coco{i}.json"
        p.write_text(text)
        rc, last = _run(["track", "--keypoints", str(p), "--out", str(tmp_path / f"c{i}.out.json")], capsys)
        _check(rc, last, p.name)


def test_fuzz_npz(scene, tmp_path, capsys):
    """Mutated and broken NPZ files: clean exits only."""
    base = tmp_path / "base.npz"
    write_npz(base, scene.frames, fps=30.0)
    arrays = dict(np.load(base, allow_pickle=False))
    for i, m in enumerate(npz_mutants(arrays, CASES, seed=3)):
        p = tmp_path / f"m{i}.npz"
        if isinstance(m, bytes):
            p.write_bytes(m)
        else:
            np.savez(p, **m)
        rc, last = _run(["track", "--keypoints", str(p), "--out", str(tmp_path / f"m{i}.json")], capsys)
        _check(rc, last, p.name)
    raw = base.read_bytes()
    for i, cut in enumerate(np.linspace(10, len(raw) - 1, 8).astype(int)):
        p = tmp_path / f"cut{i}.npz"
        p.write_bytes(raw[:cut])
        rc, last = _run(["track", "--keypoints", str(p), "--out", str(tmp_path / f"cut{i}.json")], capsys)
        _check(rc, last, p.name)
    assert zipfile.is_zipfile(base)


def _fuzz_option(texts, tmp_path, capsys, kp, option: str, stem: str, suffix: str) -> None:
    """Run ``wtrack track`` on good keypoints with each text as the file given to ``option``."""
    for i, text in enumerate(texts):
        p = tmp_path / f"{stem}{i}{suffix}"
        p.write_text(text)
        rc, last = _run(["track", "--keypoints", str(kp), option, str(p), "--out", str(tmp_path / "o.json")], capsys)
        _check(rc, last, p.name)


def test_fuzz_camera_files(scene, tmp_path, capsys):
    """Mutated camera.json and OpenCV YAML calibrations: clean exits only."""
    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    _fuzz_option(json_mutants(scene.camera.to_dict(), CASES, seed=4), tmp_path, capsys, kp, "--camera", "cam", ".json")
    c = scene.camera
    yaml = ("%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\ncamera_matrix: !!opencv-matrix\n   rows: 3\n"
            f"   cols: 3\n   dt: d\n   data: [ {c.fx}, 0., {c.cx}, 0., {c.fy}, {c.cy}, 0., 0., 1. ]\n"
            "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
            "   data: [ 0., 0., 0., 0., 0. ]\n")  # fmt: skip
    rng = np.random.default_rng(5)
    texts = []
    for i in range(CASES):
        if i % 2:
            pos = int(rng.integers(len(yaml)))
            texts.append(yaml[:pos] + str(rng.choice(list("[]:,-!%\n x9"))) + yaml[pos + 1 :])
        else:
            texts.append(yaml[: int(rng.integers(len(yaml)))])
    _fuzz_option(texts, tmp_path, capsys, kp, "--camera", "cam", ".yml")


def test_fuzz_skeleton_files(scene, tmp_path, capsys):
    """Mutated skeleton files: clean exits only."""
    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    from importlib import resources

    doc = json.loads((resources.files("wtrack") / "data" / "skeletons" / "human26.json").read_text())
    _fuzz_option(json_mutants(doc, CASES, seed=6), tmp_path, capsys, kp, "--skeleton", "sk", ".json")


@pytest.mark.parametrize("args", [["--fps", "inf"], ["--fps", "nan"], ["--fov", "0"], ["--fov", "nan"],
                                  ["--size", "1e12x720"], ["--size", "0x0"], ["--height", "inf"],
                                  ["--max-frames", "-3"], ["--min-track-frames", "x"], ["--fov", "400"]])  # fmt: skip
def test_fuzz_cli_options(scene, tmp_path, capsys, args):
    """Absurd option values: a one-line error naming the option (argparse's own errors exit 2 too)."""
    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    try:
        rc, last = _run(["track", "--keypoints", str(kp), "--out", str(tmp_path / "o.json"), *args], capsys)
    except SystemExit as e:  # argparse: usage line and exit 2
        rc, last = int(e.code), "--"
    assert rc == 2, (args, rc, last)


@pytest.mark.parametrize("flag", ["--keypoints", "--camera", "--skeleton"])
def test_special_files_are_refused_not_waited_on(scene, tmp_path, capsys, flag):
    """A FIFO (or a folder) named where a file is expected is refused at once, never read (a FIFO would block)."""
    import os

    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    fifo = tmp_path / ("pipe.npz" if flag == "--keypoints" else "pipe.json")
    os.mkfifo(fifo)
    args = ["track", "--out", str(tmp_path / "o.json")]
    args += ["--keypoints", str(fifo)] if flag == "--keypoints" else ["--keypoints", str(kp), flag, str(fifo)]
    rc, last = _run(args, capsys)
    _check(rc, last, fifo.name)
    assert rc == 2


def _expect(rc: int, last: str, name: str, valid: bool | None) -> None:
    """The oracle's verdict against the run: valid input → exit 0, invalid → exit 2 with a line naming the file."""
    if valid is None:
        _check(rc, last, name)
    elif valid and rc != 0:
        FAILURES.append(f"{name}: valid input refused: rc {rc}: {last[:200]}")
    elif not valid and not (rc == 2 and last.startswith("wtrack: error: ") and name in last):
        FAILURES.append(f"{name}: invalid input {'accepted' if rc == 0 else 'not cleanly refused'}: rc {rc}: "
                        f"{last[:200]}")  # fmt: skip


def test_fuzz_oracle_camera(scene, tmp_path, capsys):
    """Mutated camera.json files scored by the documented contract: every valid one accepted, every invalid one
    refused in one line naming the file."""
    from .fuzz_inputs import NOT_JSON, camera_valid, parsed

    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    good = scene.camera.to_dict()
    texts = json_mutants(good, 2 * CASES, seed=14) + [json.dumps(good), json.dumps({**good, "note": "x"})]
    for i, text in enumerate(texts):
        p = tmp_path / f"cam{i}.json"
        p.write_text(text)
        doc = parsed(text)
        rc, last = _run(["track", "--keypoints", str(kp), "--camera", str(p), "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, p.name, False if doc is NOT_JSON else camera_valid(doc))


def test_fuzz_oracle_coco(tmp_path, capsys):
    """Mutated COCO results scored by the documented contract."""
    from wtrack.synth import make_scene as ms

    from .fuzz_inputs import NOT_JSON, coco_valid, parsed

    sc = ms([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0))], 3, layout="coco17", noise_px=1.0, seed=1)
    doc = [{"image_id": f, "category_id": 1, "score": 0.9,
            "keypoints": np.concatenate([d.keypoints[0], d.confidence[0][:, None]], 1).ravel().round(2).tolist()}
           for f, d in enumerate(sc.frames)]  # fmt: skip
    for i, text in enumerate(json_mutants(doc, 2 * CASES, seed=12) + [json.dumps(doc)]):
        p = tmp_path / f"coco{i}.json"
        p.write_text(text)
        d = parsed(text)
        rc, last = _run(["track", "--keypoints", str(p), "--size", "1280x720", "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, p.name, False if d is NOT_JSON else coco_valid(d))


def test_fuzz_oracle_openpose(scene, tmp_path, capsys):
    """Mutated OpenPose frame files (one per folder) scored by the documented contract."""
    from .fuzz_inputs import NOT_JSON, openpose_valid, parsed

    for i, text in enumerate(json_mutants(_openpose_doc(scene.frames[1]), 2 * CASES, seed=11)):
        d = tmp_path / f"op{i}"
        d.mkdir()
        for f, det in enumerate(scene.frames):
            (d / f"clip_{f:012d}_keypoints.json").write_text(text if f == 1 else json.dumps(_openpose_doc(det)))
        doc = parsed(text)
        rc, last = _run(["track", "--keypoints", str(d), "--size", "1280x720", "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, d.name, False if doc is NOT_JSON else openpose_valid(doc))


def test_fuzz_oracle_npz(scene, tmp_path, capsys):
    """Mutated NPZ files scored by the documented contract."""
    from .fuzz_inputs import npz_valid

    base = tmp_path / "base.npz"
    write_npz(base, scene.frames, fps=30.0)
    arrays = dict(np.load(base, allow_pickle=False))
    minimal = {k: v for k, v in arrays.items() if k not in ("fps", "frame_indices")}  # the optional ones left out
    for i, m in enumerate(npz_mutants(arrays, 2 * CASES, seed=13) + [arrays, minimal]):
        p = tmp_path / f"n{i}.npz"
        if isinstance(m, bytes):
            p.write_bytes(m)
        else:
            np.savez(p, **m)
        rc, last = _run(["track", "--keypoints", str(p), "--size", "1280x720", "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, p.name, npz_valid(m))


def test_fuzz_oracle_camera_yaml(scene, tmp_path, capsys):
    """Structured mutants of an OpenCV calibration YAML scored by the documented contract."""
    from .fuzz_inputs import yaml_mutants, yaml_spec, yaml_text, yaml_valid

    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    spec = yaml_spec(scene.camera)
    for i, m in enumerate(yaml_mutants(spec, 2 * CASES, seed=15) + [spec]):
        p = tmp_path / f"cal{i}.yml"
        p.write_text(yaml_text(m))
        rc, last = _run(["track", "--keypoints", str(kp), "--camera", str(p), "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, p.name, yaml_valid(m))


def test_fuzz_oracle_skeleton(scene, tmp_path, capsys):
    """Structured mutants of the shipped human skeleton (one field each) scored by the documented contract."""
    from importlib import resources

    from .fuzz_inputs import skeleton_mutants, skeleton_valid

    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    doc = json.loads((resources.files("wtrack") / "data" / "skeletons" / "human26.json").read_text())
    for i, m in enumerate(skeleton_mutants(doc, 2 * CASES, seed=16)):
        p = tmp_path / f"sk{i}.json"
        p.write_text(json.dumps(m))
        rc, last = _run(["track", "--keypoints", str(kp), "--skeleton", str(p), "--out", str(tmp_path / "o.json")],
                        capsys)  # fmt: skip
        _expect(rc, last, p.name, skeleton_valid(m))


@pytest.mark.parametrize("args", [["--fps", "25"], ["--fov", "75"], ["--size", "640x480"], ["--height", "1.8"],
                                  ["--height", "0:1.6"], ["--max-frames", "2"], ["--min-track-frames", "0"],
                                  ["--ids", "0"], ["--frames", "1:"], ["--set", "max_age=3"],
                                  ["--preview-style", "overlay"]])  # fmt: skip
def test_fuzz_cli_valid_options_are_accepted(scene, tmp_path, capsys, args):
    """Valid option values run (exit 0): the option checks refuse only what is wrong."""
    kp = tmp_path / "kp.npz"
    write_npz(kp, scene.frames, fps=30.0)
    rc, last = _run(["track", "--keypoints", str(kp), "--out", str(tmp_path / "o.json"), *args], capsys)
    assert rc == 0, (args, last)


def test_fuzz_truncated_videos_and_models(tmp_path, capsys):
    """Truncated videos and pose models: a clean exit (0 with the frames that decode, or 2 naming the file)."""
    import cv2

    from .onnx_models import yolo_pose_model

    model = yolo_pose_model(tmp_path / "pose.onnx", [(32, 32, 30, 0.9)])
    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 64))
    for k in range(12):
        w.write(np.full((64, 64, 3), 10 * k, np.uint8))
    w.release()
    raw_video, raw_model = video.read_bytes(), model.read_bytes()
    for i, cut in enumerate(np.linspace(0, len(raw_video) - 1, 12).astype(int)):
        p = tmp_path / f"cut{i}.avi"
        p.write_bytes(raw_video[:cut])
        rc, last = _run(["track", str(p), "--model", str(model), "--out", str(tmp_path / f"v{i}.json")], capsys)
        _check(rc, last, p.name)
    for i, cut in enumerate(np.linspace(0, len(raw_model) - 1, 12).astype(int)):
        p = tmp_path / f"cut{i}.onnx"
        p.write_bytes(raw_model[:cut])
        rc, last = _run(["track", str(video), "--model", str(p), "--out", str(tmp_path / f"m{i}.json")], capsys)
        _check(rc, last, p.name)
