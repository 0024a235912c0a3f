"""Self-calibration: the floor (camera height, pitch, roll) and the focal length from the people seen."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wtrack import Camera, Tracker, TrackerConfig, load_skeleton
from wtrack.calibration import calibrate
from wtrack.camera import look_at
from wtrack.cli import main
from wtrack.io.keypoints import write_npz
from wtrack.roles import LayoutRoles
from wtrack.synth import PersonSpec, make_scene

HEIGHT_TOL = 0.05  # camera height, relative (the people's mean stature equals the population's here)
ANGLE_TOL_DEG = 1.5
STATURES = 1.70 + np.array([-0.1, -0.06, -0.03, 0.0, 0.0, 0.03, 0.06, 0.1])


def _camera(height, pitch_deg, fov_deg, roll_deg=0.0, dist=None) -> Camera:
    target = np.array([0.0, 6.0, height - 6.0 * np.tan(np.radians(pitch_deg))])
    R, t = look_at(np.array([0.0, 0.0, height]), target)
    c, s = np.cos(np.radians(roll_deg)), np.sin(np.radians(roll_deg))
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    base = Camera.from_fov(1280, 720, fov_deg)
    return Camera(base.fx, base.fy, base.cx, base.cy, 1280, 720, dist=dist, R=Rz @ R, t=Rz @ t)


def _crowd(camera, frames=90, seed=0, layout="body25"):
    """Eight people standing or walking about (mean stature 1.70 m), two crouching and one sitting."""
    rng = np.random.default_rng(seed)
    people = []
    for i, size in enumerate(STATURES):
        a, b = (rng.uniform(-3, 3), rng.uniform(3.5, 10)), (rng.uniform(-3, 3), rng.uniform(3.5, 10))
        people.append(PersonSpec(size, a, b if i % 2 else a, motion="walk" if i % 2 else "stand",
                                 facing=rng.uniform(0, 2 * np.pi), phase=i))  # fmt: skip
    for motion in ("crouch", "crouch", "sit"):
        a = (rng.uniform(-2, 2), rng.uniform(4, 8))
        people.append(PersonSpec(1.7, a, a, motion=motion, facing=rng.uniform(0, 2 * np.pi)))
    return make_scene(people, frames, camera=camera, layout=layout, noise_px=2.0, seed=seed)


def _intrinsics(cam: Camera) -> Camera:
    return Camera(cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height, dist=cam.dist)


def _angles(up):
    return np.degrees(np.arcsin(-up[2])), np.degrees(np.arctan2(up[0], -up[1]))


@pytest.mark.parametrize(
    "height, pitch, fov, roll, dist",
    [(1.0, 0.0, 60, 0.0, None), (2.0, 10.0, 60, 4.0, None), (3.0, 25.0, 60, 0.0, None), (1.6, 8.0, 40, 0.0, None),
     (2.5, 15.0, 100, 0.0, None), (1.8, 10.0, 60, 0.0, [-0.2, 0.05, 0.0, 0.0, 0.0])],
)  # fmt: skip
def test_floor_from_people(height, pitch, fov, roll, dist):
    """Given the intrinsics, the camera height, pitch and roll come from people standing, walking, crouching and
    sitting, for heights of 1-3 m, pitches of 0-25°, fields of view of 40-100° and lens distortion."""
    cam = _camera(height, pitch, fov, roll, dist)
    scene = _crowd(cam)
    roles = LayoutRoles.build(load_skeleton(), "body25")
    est = calibrate(scene.frames, _intrinsics(cam), roles, 1.70)
    true_pitch, true_roll = _angles(cam.R[:, 2])
    assert abs(est.camera_height / height - 1) < HEIGHT_TOL
    assert abs(est.pitch_deg - true_pitch) < ANGLE_TOL_DEG and abs(est.roll_deg - true_roll) < ANGLE_TOL_DEG
    assert est.pitch_observable and est.height_sd is not None and est.height_sd < 0.2
    world = est.camera(_intrinsics(cam))
    assert world.sources["R"] == "estimated" and world.sources["fx"] == "given"
    # The estimated world frame puts the true feet on the floor.
    for joints in scene.truth_joints[::30]:
        for pid, jc in joints.items():
            if scene.persons[pid].motion != "sit":
                assert abs(world.cam_to_world(jc)[:, 2].min()) < 0.1


def test_online_self_calibration_converges_within_three_seconds():
    """A tracker given only intrinsics estimates the floor online: within 3 s (90 frames at 30 fps) the camera
    height and pitch are right, standing people's feet are on the floor and people of different statures get
    different sizes."""
    cam = _camera(2.0, 10.0, 60)
    scene = _crowd(cam, frames=90)
    tr = Tracker(_intrinsics(cam), TrackerConfig(), layout="body25")
    skel = tr.skeleton
    feet = [skel.joint_index(n) for n in ("l_ankle", "r_ankle", "l_toe_end", "r_toe_end")]
    for det in scene.frames:
        states = tr.update(det)
    assert tr.floor is not None and tr.camera.has_extrinsics
    assert abs(tr.floor.camera_height / 2.0 - 1) < HEIGHT_TOL
    assert abs(tr.floor.pitch_deg - 10.0) < ANGLE_TOL_DEG
    standing = [s for s in states if s.status.value != "lost" and abs(s.size - 1.7) < 0.2]
    assert len(standing) >= 5
    assert np.median([abs(s.joints_world[feet, 2].min()) for s in standing]) < 0.06
    sizes = sorted(s.size for s in standing)
    assert sizes[-1] - sizes[0] > 0.08  # statures 1.60-1.80 m are told apart


def test_people_in_one_image_column_say_the_pitch_is_unobservable():
    """Two people side by side in the image centre, at one distance: their axes cannot tell the camera's tilt
    toward them, so the estimate says so (and assumes a level camera) instead of inventing a pitch."""
    cam = _camera(1.6, 8.0, 60)
    people = [PersonSpec(1.7, (-0.25, 5.0), (-0.25, 5.0), motion="wave", facing=-np.pi / 2),
              PersonSpec(1.7, (0.25, 5.1), (0.25, 5.1), motion="stand", facing=-np.pi / 2)]  # fmt: skip
    scene = make_scene(people, 60, camera=cam, layout="body25", noise_px=2.0, seed=3)
    est = calibrate(scene.frames, _intrinsics(cam), LayoutRoles.build(load_skeleton(), "body25"), 1.70,
                    estimate_focal=True, with_uncertainty=False)  # fmt: skip
    assert not est.pitch_observable and abs(est.pitch_deg) < 1.0
    assert est.focal_observable is False and est.focal == cam.fx  # the given focal length is kept
    assert "not observable" in est.summary()


def test_given_extrinsics_are_not_estimated_again():
    """A camera with extrinsics is used as given: no self-calibration runs."""
    cam = _camera(2.0, 10.0, 60)
    tr = Tracker(cam, TrackerConfig(), layout="body25")
    assert tr.calibration is None
    for det in _crowd(cam, frames=20).frames:
        tr.update(det)
    assert tr.camera is cam and tr.floor is None


def test_cli_estimates_the_floor_and_saves_the_camera(tmp_path):
    """``wtrack track`` on keypoints with only the image size calibrates from the whole input, records what it
    estimated in the result JSON, and ``--save-camera`` writes a camera.json that a later run reuses; a focal length
    that is given cannot be estimated again."""
    cam = _camera(2.0, 10.0, 60)
    write_npz(tmp_path / "kp.npz", _crowd(cam, frames=60).frames, fps=30.0)
    saved = tmp_path / "cam.json"
    rc = main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--size", "1280x720", "--estimate-focal", "--out",
               str(tmp_path / "r.json"), "--save-camera", str(saved), "--quiet"])  # fmt: skip
    assert rc == 0
    doc = json.loads((tmp_path / "r.json").read_text())
    c = doc["camera"]
    assert c["estimated"] is True and c["sources"]["R"] == "estimated" and c["sources"]["t"] == "estimated"
    assert abs(c["estimate"]["camera_height_m"] / 2.0 - 1) < HEIGHT_TOL
    assert "focal_observable" in c["estimate"]  # sought; its answer (kept or estimated) is recorded
    assert "joints_world" in doc["frames"][-1]["persons"][0]
    again = Camera.load(saved)
    assert again.has_extrinsics and np.allclose(again.R, np.array(c["R"]))
    rc = main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--camera", str(saved), "--out",
               str(tmp_path / "r2.json"), "--quiet"])  # fmt: skip
    assert rc == 0 and "estimated" not in json.loads((tmp_path / "r2.json").read_text())["camera"]
    assert main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--fov", "60", "--estimate-focal", "--out",
                 str(tmp_path / "r3.json"), "--quiet"]) == 2  # fmt: skip


def test_the_population_height_sets_the_scale():
    """Children (mean stature 1.30 m): the floor's scale is the population's, so told nothing the camera comes out
    1.70 / 1.30 too high and everyone too tall; told ``population_height`` the camera height and sizes are right."""
    cam = _camera(2.0, 10.0, 60)
    rng = np.random.default_rng(3)
    people = []
    for i, size in enumerate(1.30 + np.array([-0.08, -0.04, 0.0, 0.0, 0.04, 0.08])):
        a, b = (rng.uniform(-3, 3), rng.uniform(3.5, 9)), (rng.uniform(-3, 3), rng.uniform(3.5, 9))
        people.append(PersonSpec(size, a, b, motion="walk", phase=i))
    scene = make_scene(people, 90, camera=cam, layout="body25", noise_px=1.0, seed=3)
    sizes = {}
    for pop in (None, 1.30):
        tr = Tracker(_intrinsics(cam), TrackerConfig(population_height=pop), layout="body25")
        for det in scene.frames:
            states = tr.update(det)
        sizes[pop] = np.median([s.height for s in states if s.status.value != "lost"])
        ratio = tr.floor.camera_height / 2.0
        if pop is None:
            assert ratio == pytest.approx(1.70 / 1.30, rel=0.06)
        else:
            assert ratio == pytest.approx(1.0, abs=HEIGHT_TOL)
    assert sizes[1.30] == pytest.approx(1.30, rel=0.05)
    assert sizes[None] == pytest.approx(1.70, rel=0.06)
    with pytest.raises(ValueError, match="population_height"):
        TrackerConfig(population_height=-1.0)


@pytest.mark.parametrize("name", ["poses", "athletic"])
def test_dancers_and_kickers_leaning_in_place_do_not_tilt_the_floor(name):
    """wtrack eval's poses scene (a kick, a punch and two dances in place at 4.5-7.5 m) and athletic scene (a kick, a
    jump, a raised-leg dance, a dribble) at realistic noise, told the intrinsics: the leaning axes misled the
    convergence cue (poses: 20.6° for 7°), and the horizon cue, searched within ±12° of it among its inliers, did not
    correct it (pitch 13.6° / 6.2° off, camera height +74% / +48%). Searched over every pitch and read from every
    sample, the horizon cue sets the pitch within 3° (now 1.7° / 1.6°)."""
    from wtrack.eval.runner import SCENES, seed_of
    from wtrack.eval.scenes import NoiseModel, render

    from .conftest import shared_path

    spec = SCENES[name]
    placements, camera = spec.build(shared_path("data/mocap").parent.parent, spec.frames)
    scene = render(name, placements, spec.frames, camera, NoiseModel.named("realistic"),
                   seed=seed_of(name, "realistic"))  # fmt: skip
    stature = float(np.mean(list(scene.sizes.values())))
    est = calibrate(scene.frames, _intrinsics(camera), LayoutRoles.build(load_skeleton(), "body25"), stature,
                    with_uncertainty=False)  # fmt: skip
    true_pitch, _ = _angles(camera.R[:, 2])
    true_height = float(-(camera.R.T @ camera.t)[2])
    assert est.pitch_observable and abs(est.pitch_deg - true_pitch) < 3.0, (est.pitch_deg, true_pitch)
    assert abs(est.camera_height / true_height - 1) < 0.25, (est.camera_height, true_height)


def test_two_people_at_two_distances_give_the_drift_and_unmatched_detections_are_not_one_person():
    """The horizon cue's drift of log stature with log distance: two people standing at 4 m and 6.5 m, of equal
    stature, give no drift with a finite variance (two points cannot show their scatter: the statures' spread is
    assumed); detections of no known track (-1) are each their own person — lumped together, ten partial detections
    whose statures fall with distance made a third "person" with a drift of its own."""
    from wtrack.calibration import _slope

    rng = np.random.default_rng(0)
    x = np.concatenate([np.log(4.0) + 0.01 * rng.standard_normal(60), np.log(6.5) + 0.01 * rng.standard_normal(60)])
    y = np.log(1.7 / 1.6) + 0.01 * rng.standard_normal(120)
    group = np.repeat([0, 1], 60)
    slope, var = _slope(x, y, np.ones(120), group)
    assert abs(slope) < 0.05 and np.isfinite(var) and var > 0
    xu = np.log(np.linspace(3.0, 9.0, 10))
    yu = np.log(1.0) - 0.8 * (xu - xu.mean())  # partial detections: their "statures" shrink with distance
    s2, _ = _slope(np.concatenate([x, xu]), np.concatenate([y, yu]), np.ones(130),
                   np.concatenate([group, np.full(10, -1)]))  # fmt: skip
    assert abs(s2) < 0.05, s2


def test_online_self_calibration_behind_a_kicking_person():
    """wtrack eval's occlude scene (a person kicking in place at 4 m, a walker passing behind at 6.5 m; realistic
    noise) tracked with only the intrinsics: the two people's axes stand in one band of columns, so the pitch comes
    from their two distances. With the tracker's unmatched detections lumped into one "person" and two people too
    few for a between-person drift, the online estimate was pitched +5.9° off (camera height +29%)."""
    from wtrack.eval.runner import SCENES, seed_of
    from wtrack.eval.scenes import NoiseModel, render

    from .conftest import shared_path

    spec = SCENES["occlude"]
    placements, camera = spec.build(shared_path("data/mocap").parent.parent, spec.frames)
    scene = render("occlude", placements, spec.frames, camera, NoiseModel.named("realistic"),
                   seed=seed_of("occlude", "realistic"))  # fmt: skip
    stature = float(np.mean(list(scene.sizes.values())))
    tr = Tracker(_intrinsics(camera), TrackerConfig(population_height=stature), layout=scene.layout)
    for det in scene.frames:
        tr.update(det)
    true_pitch, _ = _angles(camera.R[:, 2])
    true_height = float(-(camera.R.T @ camera.t)[2])
    assert abs(tr.floor.pitch_deg - true_pitch) < 2.5, (tr.floor.pitch_deg, true_pitch)
    assert abs(tr.floor.camera_height / true_height - 1) < 0.15, (tr.floor.camera_height, true_height)


def test_tracks_whose_own_drifts_disagree_leave_the_pitch_to_the_drift_between_people():
    """Two people standing at 4.0 and 4.2 m (no drift between them, a weak cue) and five tracks whose statures drift
    with distance by +0.9, +1.0, +0.8, 0.0 and -0.2 — as standing people's do while a handheld camera tilts (their
    image size stays, their foot rays turn): their drifts disagree beyond their errors, so they do not measure one
    pitch, and the drift between people alone is kept, with its larger variance. (Pooled, the within-person drift
    gave +0.49 ± 0.06.)"""
    from wtrack.calibration import _slope

    rng = np.random.default_rng(1)
    xs, ys, gs = [], [], []
    for g, d in enumerate((4.0, 4.2)):
        xs.append(np.log(d) + 0.002 * rng.standard_normal(40))
        ys.append(0.01 * rng.standard_normal(40))
        gs.append(np.full(40, g))
    for g, (d, drift) in enumerate(((4.1, 0.9), (4.2, 1.0), (4.3, 0.8), (4.4, 0.0), (4.5, -0.2)), start=2):
        x = np.log(d) + np.linspace(-0.15, 0.15, 60)
        xs.append(x)
        ys.append(drift * (x - x.mean()) + 0.005 * rng.standard_normal(60))
        gs.append(np.full(60, g))
    x, y, g = np.concatenate(xs), np.concatenate(ys), np.concatenate(gs)
    slope, var = _slope(x, y, np.ones(len(x)), g)
    assert abs(slope) < 0.1 and var > 0.05, (slope, var)


def test_a_focal_length_the_cues_agree_on_over_a_wide_range_is_not_estimated():
    """wtrack eval's hide scene (a walker passing behind a nearer person, 60° lens) told only the image size: the
    convergence and horizon cues agree within 0.3° for every lens from 40° to 65°, so the people seen cannot tell
    the focal length; the estimate says so and keeps the given one (it took the minimum, a 38° lens: +60%)."""
    from wtrack.eval.runner import SCENES, scene_camera_as_given, seed_of
    from wtrack.eval.scenes import NoiseModel, render

    from .conftest import shared_path

    spec = SCENES["hide"]
    placements, camera = spec.build(shared_path("data/mocap").parent.parent, spec.frames)
    scene = render("hide", placements, spec.frames, camera, NoiseModel.named("realistic"),
                   seed=seed_of("hide", "realistic"))  # fmt: skip
    given, _ = scene_camera_as_given(scene.camera, "size")
    est = calibrate(scene.frames, given, LayoutRoles.build(load_skeleton(), "body25"), 1.6, estimate_focal=True,
                    with_uncertainty=False)  # fmt: skip
    assert est.focal_observable is False and est.focal == given.fx


def _street_feet(tmp_path, *extra: str) -> tuple[float, list[float], list[float]]:
    """The street video through ``wtrack track`` (no camera information): the share of tracked person-frames whose
    lower ankle is within 0.10 m of the estimated floor, the per-person median heights, and the per-person median
    vertical span of the fitted joints over the height (about 1 for a person fitted standing, less for one folded
    to fit the image)."""
    from .conftest import shared_path

    model = shared_path("models/yolo11n_pose/yolo11n-pose.onnx")
    video = shared_path("data/video/openpose_example/video.avi")
    out = tmp_path / "street.json"
    assert main(["track", str(video), "--model", str(model), "--out", str(out), "--quiet", *extra]) == 0
    doc = json.loads(out.read_text())
    assert doc["camera"]["estimated"] is True
    ankles = [doc["joint_names"].index(n) for n in ("l_ankle", "r_ankle")]
    low, heights, spans = [], {}, {}
    for frame in doc["frames"]:
        for p in frame["persons"]:
            if p["status"] == "tracked":
                z = np.asarray(p["joints_world"])[:, 2]
                low.append(z[ankles].min())
                heights.setdefault(p["id"], []).append(p["height"])
                spans.setdefault(p["id"], []).append(np.ptp(z) / p["height"])
    assert len(low) > 500
    return (float(np.mean(np.abs(np.array(low)) < 0.10)), [float(np.median(h)) for h in heights.values()],
            [float(np.median(v)) for v in spans.values()])  # fmt: skip


def test_street_video_feet_stay_on_the_self_calibrated_floor(tmp_path, capsys):
    """Issue 14's street target: the real street video with no camera information (``wtrack track`` assumes 60°,
    follows the handheld camera's turn from the background, detects every frame and estimates the floor from all
    of them): the lower ankle is within 0.10 m of the estimated floor in at least 80% of the tracked person-frames,
    the people's heights differ, and everyone is fitted standing (under a still camera's floor three of them were
    sized in the tilting first frames at 2.3-2.4 m and fitted folded, their joints spanning 69-77% of their height).
    Refined ``--offline`` the share is lower (77%: the bundle adjustment's shorter legs leave the feet a few
    centimetres up) but the floor holds."""
    share, heights, spans = _street_feet(tmp_path)
    assert "the camera turns by up to 12." in capsys.readouterr().err
    assert share >= 0.8, share
    assert np.ptp(heights) > 0.2, heights
    assert min(spans) > 0.9, spans
    share, _, spans = _street_feet(tmp_path, "--offline")
    assert share >= 0.72 and min(spans) > 0.9, (share, spans)


def test_a_recorded_video_is_calibrated_from_all_its_frames(tmp_path, capsys):
    """A recorded video without camera information is detected first and its floor estimated from all the frames,
    as keypoint input is: the online fits are then all made under the one floor they are exported in. Estimated
    while tracking (``--online-calibration``, what a webcam gets), the first seconds are fitted with no floor and
    later ones under earlier estimates, and in the final estimate's world frame their feet float and sink: on the
    street video 88% of the tracked lower ankles are within 0.10 m of the floor against 51% (online, the camera is
    taken as still: 77% from all the frames so)."""
    share, _, _ = _street_feet(tmp_path)
    assert "floor estimated from the whole input" in capsys.readouterr().err
    online, _, _ = _street_feet(tmp_path, "--online-calibration")
    assert share >= 0.72 and online < share - 0.2, (share, online)
