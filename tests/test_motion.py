"""A turning camera: its rotation measured from the background, and the tracker keeping the world still with it."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wtrack import Camera, Detections, Tracker, TrackerConfig
from wtrack.cli import main
from wtrack.io.motion import CameraRotation
from wtrack.synth import PersonSpec, make_scene

from .onnx_models import yolo_pose_model

W, H = 640, 360


def _texture(seed: int = 0) -> np.ndarray:
    """A background with corners everywhere: random boxes and discs on blurred noise (BGR)."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), (0, 0), 3)
    for _ in range(250):
        x, y = int(rng.integers(0, W)), int(rng.integers(0, H))
        c = tuple(int(v) for v in rng.integers(0, 255, 3))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + int(rng.integers(4, 30)), y + int(rng.integers(4, 30))), c, -1)
        else:
            cv2.circle(img, (x, y), int(rng.integers(3, 12)), c, -1)
    return img


def _turns(n: int) -> list[np.ndarray]:
    """A slow pan, tilt and roll: 0 → (6°, −3°, 2°) about the camera's y, x and z axes over ``n`` frames."""
    t = np.linspace(0.0, 1.0, n)
    return [Rotation.from_euler("yxz", [6.0 * s, -3.0 * s, 2.0 * s], degrees=True).as_matrix() for s in t]


def _seen(camera: Camera, base: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The background as the camera turned by R sees it (x_frame = R · x_first): a homography of the first view."""
    Hm = camera.K @ R @ np.linalg.inv(camera.K)
    return cv2.warpPerspective(base, Hm, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(a @ b.T).magnitude()))


def test_rotation_from_the_background_with_a_moving_person_masked():
    cam = Camera.from_fov(W, H, 60.0)
    base = _texture()
    turns = _turns(40)
    est = CameraRotation(cam)
    errors = []
    for i, R in enumerate(turns):
        img = _seen(cam, base, R)
        # Someone crossing fast in front: their own texture moves against the background, inside their box.
        x = 60 + 12 * i
        img[120:330, x : x + 70] = np.roll(base[20:230, 300:370], 7 * i, axis=0)
        kp = np.stack(np.meshgrid([x + 5.0, x + 65.0], np.linspace(125, 325, 9)), -1).reshape(-1, 2)[:17]
        det = est(img, Detections(kp[None], np.full((1, 17), 0.9), "coco17", index=i))
        errors.append(_angle(det.rotation, R))
    assert est.held == 0
    assert max(errors) < 0.15, np.round(errors, 3)  # a 6° pan followed to within a tenth of a degree or so
    assert _angle(turns[-1], np.eye(3)) > 6.0  # (the camera did turn)


def test_frames_without_background_keep_the_last_orientation():
    cam = Camera.from_fov(W, H, 60.0)
    base = _texture(1)
    est = CameraRotation(cam)
    turns = _turns(10)
    for i, R in enumerate(turns[:5]):
        est(_seen(cam, base, R), Detections.empty(17, index=i))
    kept = est.rotation.copy()
    det = est(np.full((H, W, 3), 90, np.uint8), Detections.empty(17, index=5))  # a blank frame: nothing to follow
    assert est.held == 1 and np.allclose(det.rotation, kept)
    with pytest.raises(ValueError, match="rotation must be a 3x3 rotation"):
        Detections.empty(17).__class__(np.zeros((0, 17, 2)), np.zeros((0, 17)), rotation=np.eye(3) * 2)
    with pytest.raises(ValueError, match="rotation must be a 3x3 rotation"):  # a mirror is not a rotation
        Detections(np.zeros((0, 17, 2)), np.zeros((0, 17)), rotation=np.diag([1.0, 1.0, -1.0]))


def _turned(scene, cam: Camera, turns: list[np.ndarray]) -> list[Detections]:
    """The scene's detections as a camera turned by each frame's rotation sees them (same people, same world)."""
    out = []
    for det, R in zip(scene.frames, turns, strict=True):
        px, _ = cam.unrotate(det.keypoints, R.T)  # rays of the still camera → the turned camera's pixels
        out.append(Detections(px, det.confidence, det.layout, index=det.index, rotation=R))
    return out


def test_a_turning_camera_keeps_standing_people_still_in_the_world():
    """Two people standing still, the camera panning 6°: with each frame's rotation the world roots stay put (as
    with a still camera); without it they sweep sideways with the pan."""
    people = [PersonSpec(1.75, (-0.8, 5.0), (-0.8, 5.0)), PersonSpec(1.62, (0.9, 6.0), (0.9, 6.0))]
    scene = make_scene(people, 60, layout="coco17", fps=30.0, noise_px=0.5, seed=3)
    cam = scene.camera
    turned = _turned(scene, cam, _turns(60))
    cfg = TrackerConfig(confirm_frames=1)

    def roots(frames) -> dict[int, np.ndarray]:
        tr = Tracker(cam, cfg, layout="coco17")
        got: dict[int, list] = {}
        for det in frames:
            for s in tr.update(det):
                got.setdefault(s.id, []).append(s.joints_world[0])
        return {k: np.array(v[10:]) for k, v in got.items() if len(v) > 30}

    still, followed = roots(scene.frames), roots(turned)
    ignored = roots([Detections(d.keypoints, d.confidence, d.layout, index=d.index) for d in turned])
    assert len(still) == len(followed) == 2
    for a, b in zip(sorted(still.values(), key=lambda r: r[0, 0]), sorted(followed.values(), key=lambda r: r[0, 0]),
                    strict=True):  # fmt: skip
        assert np.ptp(b[:, :2], axis=0).max() < 0.15  # still in the world
        assert np.abs(np.median(a, 0) - np.median(b, 0)).max() < 0.1  # where the still camera put them
    sweep = [np.ptp(r[:, :2], axis=0).max() for r in ignored.values()]
    assert min(sweep) > 0.4, sweep  # without the rotation the pan moves them by half a metre and more


@pytest.mark.parametrize("stages", ["--no-pipeline", "--pipeline"])
def test_cli_rotating_camera_writes_per_frame_orientation(tmp_path, capsys, stages):
    """``--camera-motion rotating`` on a panning video: the result JSON's frames carry the camera's orientation,
    the USD camera is time-sampled; keypoint input is refused in one line."""
    from pxr import Usd, UsdGeom

    cam = Camera.from_fov(W, H, 60.0)
    base = _texture(2)
    video = tmp_path / "pan.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
    turns = _turns(12)
    for R in turns:
        writer.write(_seen(cam, base, R))
    writer.release()
    model = yolo_pose_model(tmp_path / "m.onnx", [(32.0, 32.0, 40.0, 0.9)])
    out, usd = tmp_path / "r.json", tmp_path / "r.usda"
    rc = main(["track", str(video), "--model", str(model), "--fov", "60", "--camera-motion", "rotating", stages,
               "--out", str(out), "--usd", str(usd), "--preview", str(tmp_path / "p.mp4"), "--quiet"])  # fmt: skip
    assert rc == 0
    doc = json.loads(out.read_text())
    got = [Rotation.from_quat(f["camera_rotation"]).as_matrix() for f in doc["frames"]]
    assert len(got) == 12 and max(_angle(g, R) for g, R in zip(got, turns, strict=True)) < 0.3
    stage = Usd.Stage.Open(str(usd))
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Camera"))
    m0 = np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode(0.0)))
    m11 = np.array(xf.ComputeLocalToWorldTransform(Usd.TimeCode(11.0)))
    assert _angle(m0[:3, :3].T, m11[:3, :3].T) > 6.0  # the exported camera turns with the real one
    capsys.readouterr()
    kp = tmp_path / "kp.npz"
    np.savez(kp, keypoints=np.zeros((3, 1, 17, 3)), layout="coco17")
    assert main(["track", "--keypoints", str(kp), "--camera-motion", "rotating", "--quiet"]) == 2
    assert "--camera-motion rotating follows the video's background" in capsys.readouterr().err
    assert main(["track", "--keypoints", str(kp), "--online-calibration", "--quiet"]) == 2
    assert "--online-calibration is for video" in capsys.readouterr().err


def test_auto_camera_motion_follows_a_turning_recorded_video_and_drops_a_still_ones(tmp_path, capsys):
    """``--camera-motion auto`` (the default) on a recorded video whose floor is estimated: the camera's rotation
    is measured while detecting and kept where it turns (the JSON's frames carry it), dropped where it stays
    within ``AUTO_TURN_DEG`` (a still camera's output is as before: no per-frame orientation)."""
    cam = Camera.from_fov(W, H, 60.0)
    base = _texture(3)
    model = yolo_pose_model(tmp_path / "m.onnx", [(32.0, 32.0, 40.0, 0.9)])
    docs = {}
    for name, turns in (("pan", _turns(12)), ("still", [np.eye(3)] * 12)):
        video = tmp_path / f"{name}.avi"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (W, H))
        for R in turns:
            writer.write(_seen(cam, base, R))
        writer.release()
        out = tmp_path / f"{name}.json"
        assert main(["track", str(video), "--model", str(model), "--fov", "60", "--out", str(out), "--quiet"]) == 0
        docs[name] = (json.loads(out.read_text()), capsys.readouterr().err)
    pan, err = docs["pan"]
    got = [Rotation.from_quat(f["camera_rotation"]).as_matrix() for f in pan["frames"]]
    assert max(_angle(g, R) for g, R in zip(got, _turns(12), strict=True)) < 0.3
    turned = re.search(r"the camera turns by up to ([0-9.]+)°", err)
    assert turned and 5.0 < float(turned.group(1)) < 8.0, err
    still, err = docs["still"]
    assert len(still["frames"]) == 12 and not any("camera_rotation" in f for f in still["frames"])
    assert "the camera turns" not in err
    # The model finds the person at the same pixels in every frame of both videos: the reprojected keypoints are
    # each frame's own pixels in both (the first frame's camera's, they would be ~50 px apart by the last frame).
    last = [np.asarray(d["frames"][-1]["persons"][0]["keypoints_2d"]) for d in (pan, still)]
    assert np.abs(last[0] - last[1]).max() < 10.0, np.abs(last[0] - last[1]).max()


def test_self_calibration_under_a_turning_camera_needs_the_rotation():
    """People walking, the camera panning 8°, tilting 5° and rolling 4° over 5 s, intrinsics only: with each frame's
    rotation the floor found from the whole input is the still camera's; ignoring it, the camera height is off."""
    from wtrack.calibration import calibrate
    from wtrack.roles import LayoutRoles
    from wtrack.skeleton import load_skeleton

    people = [PersonSpec(1.60 + 0.06 * i, (-3 + 1.2 * i, 5 + 1.5 * (i % 3)), (3 - 1.1 * i, 6 + 1.2 * ((i + 1) % 3)),
                         motion="walk", phase=0.3 * i) for i in range(5)]  # fmt: skip
    frames = 150
    scene = make_scene(people, frames, layout="coco17", fps=30.0, noise_px=1.5, seed=4)
    cam = scene.camera
    intrinsics = Camera(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height)
    turns = [Rotation.from_euler("yxz", [8 * s, -5 * s, 4 * s], degrees=True).as_matrix()
             for s in np.linspace(0, 1, frames)]  # fmt: skip
    skeleton = load_skeleton()
    roles = LayoutRoles.build(skeleton, "coco17")

    def floor(with_rotation: bool):
        seen = []
        for det, R in zip(scene.frames, turns, strict=True):
            px, _ = intrinsics.unrotate(det.keypoints, R.T)
            conf = np.where(intrinsics.in_image(px), det.confidence, 0.0)  # the turned camera's own image cut
            seen.append(Detections(px, conf, "coco17", index=det.index, rotation=R if with_rotation else None))
        return calibrate(seen, intrinsics, roles, skeleton.size_default)

    truth = calibrate(scene.frames, intrinsics, roles, skeleton.size_default)  # the still camera's estimate
    given, ignored = floor(True), floor(False)
    assert abs(given.camera_height / truth.camera_height - 1) < 0.02
    assert np.degrees(np.arccos(np.clip(given.up_cam @ truth.up_cam, -1, 1))) < 0.3
    assert abs(ignored.camera_height / truth.camera_height - 1) > 0.08  # the pan and roll smear the floor


def test_npz_keypoints_carry_the_camera_rotation(tmp_path):
    """Detections saved with their rotations and read back give the same tracking as the originals; a damaged
    rotation array is a one-line error naming the file."""
    from wtrack.io.keypoints import read_npz, write_npz

    people = [PersonSpec(1.75, (-0.8, 5.0), (-0.8, 5.0))]
    scene = make_scene(people, 20, layout="coco17", fps=30.0, noise_px=0.5, seed=3)
    turned = _turned(scene, scene.camera, _turns(20))
    path = write_npz(tmp_path / "kp.npz", turned, fps=30.0)
    back = read_npz(path).frames
    assert all(np.allclose(a.rotation, b.rotation, atol=1e-6) for a, b in zip(turned, back, strict=True))
    cfg = TrackerConfig(confirm_frames=1)
    one, two = Tracker(scene.camera, cfg, layout="coco17"), Tracker(scene.camera, cfg, layout="coco17")
    for a, b in zip(turned, back, strict=True):
        sa, sb = one.update(a), two.update(b)
    np.testing.assert_allclose(sa[0].joints_world, sb[0].joints_world, atol=2e-3)
    with np.load(path) as z:
        arrays = dict(z)
    arrays["camera_rotation"] = arrays["camera_rotation"][:, :2]
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="bad.npz: 'camera_rotation' must hold one 3x3 rotation matrix per frame"):
        read_npz(tmp_path / "bad.npz")
    arrays["camera_rotation"] = np.tile(np.diag([1.0, 1.0, -1.0]), (len(arrays["frame_indices"]), 1, 1))
    np.savez(tmp_path / "mirror.npz", **arrays)
    with pytest.raises(ValueError, match="mirror.npz: 'camera_rotation' must hold one 3x3 rotation"):
        read_npz(tmp_path / "mirror.npz")
