"""The tracker on synthetic scenes made from the skeleton itself (paper §4; issue: fully automatic tracker)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wtrack import Camera, Detections, Tracker, TrackerConfig, TrackStatus, track_batch
from wtrack.synth import EVAL_JOINTS, PersonSpec, default_camera, make_scene

ROOT_REL_TOL_MM = 12.0
ROOT_DEPTH_TOL = 0.02


def _with_sizes(scene, det, f):
    sizes = np.array([scene.persons[i].size for i in scene.truth_ids[f]])
    return Detections(det.keypoints, det.confidence, det.layout, size=sizes, index=det.index)


def _run(scene, cfg, give_sizes=False):
    """Track the scene; returns per-frame {truth id: state} and the tracker."""
    tr = Tracker(scene.camera, cfg, layout=scene.layout)
    out = []
    for f, det in enumerate(scene.frames):
        states = tr.update(_with_sizes(scene, det, f) if give_sizes else det)
        out.append({scene.truth_ids[f][s.detection]: s for s in states if s.detection >= 0})
    return out, tr


def _errors(scene, result):
    ji = [scene.skeleton.joint_index(n) for n in EVAL_JOINTS]
    rel, root, absolute = {}, {}, {}
    for f, frame in enumerate(result):
        for pid, s in frame.items():
            gt = scene.truth_joints[f][pid]
            est = s.joints_cam
            rel.setdefault(pid, []).append(np.linalg.norm((est[ji] - est[0]) - (gt[ji] - gt[0]), axis=1).mean())
            root.setdefault(pid, []).append(np.linalg.norm(est[0] - gt[0]) / gt[0, 2])
            absolute.setdefault(pid, []).append(np.linalg.norm(est[ji] - gt[ji], axis=1).mean())
    return rel, root, absolute


def test_zero_noise_recovers_joints_and_root():
    """At zero noise the solve recovers root-relative joints within 12 mm and the root within 2% of its depth.

    The walkers' residual (10-12 mm, wrists 20-30 mm, periodic with the gait, the same at 100 iterations) is an
    ambiguity the priors resolve, not round-off: without them the clavicles' swing trades against the arms' and
    the shoulders' width against their turn (BODY_25 has no keypoint between the neck and the shoulder)."""
    persons = [
        PersonSpec(1.62, (-2.0, 5.0), (2.0, 5.2), motion="walk"),
        PersonSpec(1.78, (0.6, 4.0), (0.6, 4.0), motion="stand", facing=-np.pi / 2),
        PersonSpec(1.70, (1.8, 7.0), (-1.8, 7.0), motion="walk", phase=2.0),
    ]
    scene = make_scene(persons, 40, layout="body25", seed=3)
    # The temporal, pose and floor priors trade bias for variance; with exact input they only add bias (the
    # synthetic walkers' feet sink 1.7 cm into the floor), so they are off.
    cfg = TrackerConfig(w_smooth=0.0, w_pose=0.0, w_prior=0.0, w_floor=0.0, w_contact=0.0)
    result, _ = _run(scene, cfg, give_sizes=True)
    rel, root, _ = _errors(scene, result)
    assert set(rel) == {0, 1, 2}
    for pid in rel:
        assert np.mean(rel[pid]) * 1e3 <= ROOT_REL_TOL_MM, (pid, np.mean(rel[pid]) * 1e3)
        assert np.max(root[pid]) <= ROOT_DEPTH_TOL, (pid, np.max(root[pid]))


@pytest.mark.parametrize("noise_px", [0.0, 2.0])
def test_three_people_crossing_keep_their_ids(noise_px):
    """Three people crossing in front of each other keep one id each, with and without noise."""
    persons = [
        PersonSpec(1.65, (-2.2, 4.5), (2.2, 4.5), motion="walk"),
        PersonSpec(1.80, (2.2, 5.5), (-2.2, 5.5), motion="walk", phase=1.0),
        PersonSpec(1.72, (-2.0, 6.5), (2.0, 5.0), motion="walk", phase=2.0),
    ]
    scene = make_scene(persons, 60, layout="body25", noise_px=noise_px, seed=4)
    result, tr = _run(scene, TrackerConfig())
    ids_of = {}
    for frame in result:
        for pid, s in frame.items():
            ids_of.setdefault(pid, set()).add(s.id)
    assert {pid: len(v) for pid, v in ids_of.items()} == {0: 1, 1: 1, 2: 1}
    assert len(set().union(*ids_of.values())) == 3
    assert tr.ids_issued == 3  # no spurious track was ever created


def test_entering_person_gets_an_id_within_three_frames():
    """A person walking into view gets a new id within 3 frames of being fully visible."""
    persons = [
        PersonSpec(1.70, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2),
        PersonSpec(1.75, (-5.5, 6.0), (0.5, 6.0), motion="walk", first=5),
    ]
    scene = make_scene(persons, 70, layout="body25", noise_px=1.0, seed=5)
    first_full = next(f for f, full in enumerate(scene.fully_visible) if 1 in full)
    result, _ = _run(scene, TrackerConfig())
    got = next(f for f, frame in enumerate(result) if 1 in frame)
    assert got - first_full <= 3
    assert result[got][1].status == TrackStatus.NEW
    assert result[got][1].id != result[got][0].id


@pytest.mark.parametrize("max_age", [0, 3])
def test_leaving_person_is_deleted_within_max_age_plus_one(max_age):
    """A person who leaves (stops being detected) is gone from the output within max_age + 1 frames."""
    persons = [
        PersonSpec(1.70, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2),
        PersonSpec(1.75, (-1.5, 4.5), (-1.5, 4.5), motion="stand", facing=-np.pi / 2, last=20),
    ]
    scene = make_scene(persons, 35, layout="body25", noise_px=1.0, seed=6)
    tr = Tracker(scene.camera, TrackerConfig(max_age=max_age), layout="body25")
    alive_until = None
    track_id = None
    for f, det in enumerate(scene.frames):
        states = tr.update(det)
        if f == 20:
            track_id = next(s.id for s in states if s.detection >= 0 and scene.truth_ids[f][s.detection] == 1)
        if track_id is not None and any(s.id == track_id for s in states):
            alive_until = f
            lost = [s for s in states if s.id == track_id][0]
            if f > 20:
                assert lost.status == TrackStatus.LOST
    assert alive_until is not None
    assert alive_until - 20 <= max_age + 1
    assert alive_until - 20 == max_age  # kept exactly max_age frames, then deleted


def test_paper_preset_shows_the_ablations():
    """Paper preset: the unscaled default skeleton is clearly worse; without root localisation the fit fails."""
    persons = [
        PersonSpec(1.52, (-2.0, 5.0), (2.0, 5.5), motion="walk"),
        PersonSpec(1.95, (2.0, 6.5), (-2.0, 6.0), motion="walk", phase=1.0),
    ]
    scene = make_scene(persons, 40, layout="body25", noise_px=1.0, seed=2)

    def mpjpe(cfg):
        result, _ = _run(scene, cfg)
        _, _, absolute = _errors(scene, result)
        conf = [s.confidence for frame in result for s in frame.values()]
        return np.mean([e for v in absolute.values() for e in v]), np.mean(conf)

    full, conf_full = mpjpe(TrackerConfig.paper())
    unscaled, _ = mpjpe(TrackerConfig.paper(adapt_size=False))
    no_loc, conf_no_loc = mpjpe(TrackerConfig.paper(localize_root=False))
    assert conf_full > 0.9
    assert unscaled > 1.5 * full
    assert no_loc > 5 * full and conf_no_loc < 0.1


def _fresh_tracker():
    return Tracker(default_camera(), TrackerConfig(), layout="coco17")


def _good_detection(rng=None):
    persons = [PersonSpec(1.7, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2)]
    return make_scene(persons, 1, layout="coco17").frames[0]


@pytest.mark.parametrize(
    "case",
    ["empty", "low_confidence", "nan", "inf", "outside_image", "zero_size", "negative_confidence"],
)
def test_bad_frames_neither_crash_nor_spawn(case):
    """Degenerate frames produce no track and leave the tracker usable: the next good frames start a track, reported
    once confirmed."""
    tr = _fresh_tracker()
    good = _good_detection()
    kp, conf = good.keypoints.copy(), good.confidence.copy()
    if case == "empty":
        det = Detections.empty(17, "coco17")
    elif case == "low_confidence":
        det = Detections(kp, conf * 0.1, "coco17")  # below any detector's noise floor (spawning needs 0.1)
    elif case == "nan":
        kp[:] = np.nan
        det = Detections(kp, conf, "coco17")
    elif case == "inf":
        kp[..., 0] = np.inf
        det = Detections(kp, conf, "coco17")
    elif case == "outside_image":
        det = Detections(kp + 5000.0, conf, "coco17")
    elif case == "zero_size":
        det = Detections(np.full_like(kp, 300.0), conf, "coco17")
    else:
        det = Detections(kp, -conf, "coco17")
    for _ in range(3):
        assert tr.update(det) == []
    assert tr.track_count == 0
    for _ in range(tr.config.confirm_frames - 1):
        assert tr.update(good) == []  # tentative
    states = tr.update(good)
    assert len(states) == 1 and states[0].status == TrackStatus.NEW
    assert np.all(np.isfinite(states[0].joints_cam))


def test_nan_keypoints_inside_a_tracked_person_are_ignored():
    """A few NaN keypoints in a tracked person's detection are treated as missing, not propagated."""
    tr = _fresh_tracker()
    good = _good_detection()
    for _ in range(tr.config.confirm_frames):
        tr.update(good)
    kp = good.keypoints.copy()
    kp[0, [9, 10]] = np.nan
    states = tr.update(Detections(kp, good.confidence, "coco17"))
    assert len(states) == 1 and states[0].status == TrackStatus.TRACKED
    assert np.all(np.isfinite(states[0].joints_cam))
    assert np.isnan(states[0].residuals[9]) and np.isnan(states[0].residuals[10])


def test_wrong_layout_or_keypoint_count_is_a_clear_error():
    """Detections of another layout or keypoint count raise ValueError naming both."""
    tr = _fresh_tracker()
    with pytest.raises(ValueError, match="layout 'body25'.*expects 'coco17'"):
        tr.update(Detections(np.zeros((1, 25, 2)), np.ones((1, 25)), "body25"))
    with pytest.raises(ValueError, match="17 keypoints.*25"):
        tr.update(Detections(np.zeros((1, 25, 2)), np.ones((1, 25)), "coco17"))


def test_ids_are_unique_and_never_reused_and_capacity_grows():
    """More people than slots grow the capacity; ids stay unique across deletions and reset()."""
    persons = [
        PersonSpec(1.7, (x, 6.0), (x, 6.0), motion="stand", facing=-np.pi / 2) for x in np.linspace(-2.5, 2.5, 6)
    ]
    scene = make_scene(persons, 3, layout="coco17", seed=7)
    tr = Tracker(scene.camera, TrackerConfig(capacity=2, max_age=0, confirm_frames=1), layout="coco17")
    states = tr.update(scene.frames[0])
    assert len(states) == 6 and tr.capacity >= 6
    first_ids = {s.id for s in states}
    states = tr.update(scene.frames[1])
    assert {s.id for s in states} == first_ids
    tr.update(Detections.empty(17, "coco17"))
    assert tr.track_count == 0
    tr.reset()
    states = tr.update(scene.frames[2])
    assert not first_ids & {s.id for s in states}


def test_world_frame_output_with_extrinsics():
    """With extrinsics, joints_world is R^T (x_cam - t), and the feet stand near the floor."""
    scene = make_scene([PersonSpec(1.7, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2)], 3, layout="body25")
    tr = Tracker(scene.camera, TrackerConfig(), layout="body25")
    for det in scene.frames:
        states = tr.update(det)
    s = states[0]
    np.testing.assert_allclose(s.joints_world, scene.camera.cam_to_world(s.joints_cam))
    toe = scene.skeleton.joint_index("l_toe_end")
    assert abs(s.joints_world[toe, 2]) < 0.05
    no_ext = Tracker(Camera.from_fov(1280, 720), TrackerConfig(confirm_frames=1), layout="body25")
    assert no_ext.update(scene.frames[0])[0].joints_world is None


def test_lens_distortion_is_removed_before_fitting():
    """With a distorted camera, fitting the undistorted keypoints gives the accuracy of a pinhole camera (0.5 mm),
    where fitting the distorted keypoints as if they were a pinhole's does clearly worse (joints 27.9 → 32.7 mm,
    root 2.1% → 3.1% of its depth at zero noise)."""
    base = default_camera()
    distorted = Camera(base.fx, base.fy, base.cx, base.cy, base.width, base.height,
                       dist=[-0.25, 0.08, 0.001, -0.001, 0.0], R=base.R, t=base.t)  # fmt: skip
    persons = [PersonSpec(1.7, (-2.0, 4.5), (2.0, 4.8), motion="walk")]
    errs, roots = {}, {}
    # With the priors (the defaults) the solve is well determined. Without any, the walk has two basins 5 mm apart
    # (the shoulders' width against their turn, the clavicles' swing against the arms') and round-off picked one:
    # the pinhole and distorted runs landed in either, whatever the iterations.
    for name, cam, fitted_with in (("pinhole", base, base), ("distorted", distorted, distorted),
                                   ("ignored", distorted, base)):  # fmt: skip
        scene = dataclasses.replace(make_scene(persons, 20, camera=cam, layout="body25", seed=8), camera=fitted_with)
        result, _ = _run(scene, TrackerConfig(), give_sizes=True)
        rel, root, _ = _errors(scene, result)
        errs[name], roots[name] = np.mean(rel[0]) * 1e3, np.mean(root[0])
    assert abs(errs["distorted"] - errs["pinhole"]) < 0.5, errs
    assert errs["ignored"] > errs["distorted"] + 3.0 and roots["ignored"] > 1.3 * roots["distorted"], (errs, roots)


def test_batch_equals_sequential():
    """Sequences tracked side by side in one set of arrays give the same ids and joints (1e-4 m) as one by one."""
    scenes = []
    for k in range(3):
        persons = [
            PersonSpec(1.6 + 0.1 * k, (-2.0, 4.5 + k), (2.0, 5.0 + k), motion="walk", phase=k),
            PersonSpec(1.75, (1.5, 6.0), (-1.5, 5.5), motion="walk", first=5 * k, last=30 + 5 * k),
        ]
        scenes.append(make_scene(persons, 40 + 5 * k, layout="coco17", noise_px=1.5, seed=30 + k))
    cfg = TrackerConfig()
    batch = track_batch([s.frames for s in scenes], [s.camera for s in scenes], cfg, layout="coco17")
    for scene, got in zip(scenes, batch, strict=True):
        tr = Tracker(scene.camera, cfg, layout="coco17")
        want = [tr.update(d) for d in scene.frames]
        assert len(got) == len(want)
        for g, w in zip(got, want, strict=True):
            assert [s.id for s in g] == [s.id for s in w]
            assert [s.status for s in g] == [s.status for s in w]
            for a, b in zip(g, w, strict=True):
                np.testing.assert_allclose(a.joints_cam, b.joints_cam, atol=1e-4)


def test_a_person_hidden_for_seconds_gets_their_id_back():
    """A person whose detections vanish for 1.5 s (an occlusion, or leaving the view) and who reappears near where
    they were predicted keeps their id; someone appearing elsewhere gets a new one; hidden frames are not reported."""
    persons = [PersonSpec(1.75, (-1.5, 5.0), (1.5, 5.0), motion="walk"),
               PersonSpec(1.60, (2.5, 8.0), (2.5, 8.0), motion="stand", facing=-np.pi / 2, first=70)]  # fmt: skip
    scene = make_scene(persons, 110, layout="body25", noise_px=1.0, seed=4)
    hidden = range(20, 65)  # 45 frames at 30 fps
    tr = Tracker(scene.camera, TrackerConfig(), layout="body25")
    reported = []
    for f, det in enumerate(scene.frames):
        keep = [i for i, pid in enumerate(scene.truth_ids[f]) if not (pid == 0 and f in hidden)]
        det = Detections(det.keypoints[keep], det.confidence[keep], det.layout, index=f)
        reported.append({s.id: s for s in tr.update(det)})
    first_id = next(iter(reported[10]))
    assert all(first_id not in reported[f] for f in range(30, 65))  # dormant: not reported
    assert first_id in reported[70] and reported[70][first_id].status == TrackStatus.TRACKED
    assert len(reported[100]) == 2 and tr.ids_issued == 2  # the newcomer has the only new id
    no_reid = Tracker(scene.camera, TrackerConfig(reid_frames=0), layout="body25")
    for f, det in enumerate(scene.frames):
        keep = [i for i, pid in enumerate(scene.truth_ids[f]) if not (pid == 0 and f in hidden)]
        no_reid.update(Detections(det.keypoints[keep], det.confidence[keep], det.layout, index=f))
    assert no_reid.ids_issued == 3  # without re-identification the returning person is someone new


def test_batch_slots_are_reclaimed_from_dormant_tracks():
    """In a batch (fixed slots), people who come and go do not exhaust the slots: dormant tracks give theirs up."""
    persons = [PersonSpec(1.7, (x, 6.0), (x, 6.0), motion="stand", facing=-np.pi / 2, first=10 * i, last=10 * i + 8)
               for i, x in enumerate(np.linspace(-2.0, 2.0, 5))]  # fmt: skip
    scene = make_scene(persons, 50, layout="coco17", seed=2)
    (states,) = track_batch([scene.frames], scene.camera, TrackerConfig(max_age=2), layout="coco17", capacity=2)
    assert len({s.id for frame in states for s in frame}) == 5


@pytest.mark.parametrize("motion", ["crouch", "sit"])
def test_a_crouching_or_sitting_person_seen_from_the_front_is_not_mirrored(motion):
    """Exact keypoints of a person crouching (or sitting) facing the camera: started only from the standing rest
    pose the fit mirrors the thighs in depth (~190-250 mm error); the bent start hypothesis, solved in a spare slot
    of the same launch, is kept because it explains the keypoints clearly better. The hypothesis slots are never
    reported as tracks."""
    scene = make_scene([PersonSpec(1.70, (0.3, 4.5), (0.3, 4.5), motion=motion, facing=-1.3)], 30, layout="body25",
                       seed=3)  # fmt: skip
    err = {}
    for on in (True, False):
        result, tr = _run(scene, TrackerConfig(pose_hypotheses=on), give_sizes=True)
        rel, _, _ = _errors(scene, result)
        err[on] = np.mean(rel[0][5:]) * 1e3
        tentative = tr.config.confirm_frames - 1  # the track's first frames are not reported
        assert tr.ids_issued == 1 and all(len(f) == 1 for f in result[tentative:])
    assert err[True] < 60.0 and err[True] < 0.3 * err[False], err


def test_known_heights_per_track_id_are_the_exported_heights():
    """``heights`` (``--height ID:M``) sizes those tracks so that their exported stature (segment scales included)
    is the given one, within 0.3%; other tracks are sized from the floor as before."""
    from wtrack.record import Recording

    people = [PersonSpec(1.62, (-1.5, 5.0), (-0.5, 5.0), motion="walk"),
              PersonSpec(1.90, (1.5, 5.5), (0.5, 5.5), motion="walk", phase=1.0),
              PersonSpec(1.75, (0.0, 7.0), (0.0, 7.5), motion="walk", phase=2.0)]  # fmt: skip
    scene = make_scene(people, 40, layout="body25", noise_px=1.0, seed=4)
    base = Tracker(scene.camera, TrackerConfig(), layout="body25")
    for det in scene.frames:
        states = base.update(det)
    ids = sorted(s.id for s in states)
    free = {s.id: s.height for s in states}
    given = {ids[0]: 1.50, ids[1]: 2.05}
    cfg = TrackerConfig(heights=",".join(f"{k}:{v}" for k, v in given.items()))
    tracker = Tracker(scene.camera, cfg, layout="body25")
    rec = Recording.for_tracker(tracker, 30.0)
    for det in scene.frames:
        states = tracker.update(det)
        rec.add(det.index, states)
    by_id = {s.id: s for s in states}
    for tid, want in given.items():
        assert abs(by_id[tid].height / want - 1) < 0.003, (tid, by_id[tid].height, want)
        assert abs(rec.stature(rec.tracks[tid]) / want - 1) < 0.003
    assert abs(by_id[ids[2]].height - free[ids[2]]) < 0.02  # the third is sized as without the option
    with pytest.raises(ValueError, match="expected ID:METRES"):
        TrackerConfig(heights="0:7")


def test_a_person_first_seen_crouching_is_sized_again_once_upright():
    """Sized from ground-plane estimates of crouching frames a person comes out far too short; the frames in which
    the fit stands upright size them again (``size_upright``), which sizing from the first frames alone never does."""
    crouch = make_scene([PersonSpec(1.80, (0.0, 5.0), (0.0, 5.0), motion="crouch")], 20, layout="coco17", seed=1,
                        noise_px=0.5)  # fmt: skip
    stand = make_scene([PersonSpec(1.80, (0.0, 5.0), (0.0, 5.0), motion="stand")], 60, layout="coco17", seed=2,
                       noise_px=0.5)  # fmt: skip
    frames = [dataclasses.replace(d, index=i) for i, d in enumerate(crouch.frames + stand.frames)]

    def size(upright: bool) -> float:
        tracker = Tracker(crouch.camera, TrackerConfig(size_upright=upright, confirm_frames=1), layout="coco17")
        for det in frames:
            states = tracker.update(det)
        assert len(states) == 1
        return float(states[0].size)

    assert abs(size(True) / 1.80 - 1) < 0.03
    assert size(False) < 1.3  # the crouch's estimates, kept for good


@pytest.mark.parametrize("size_frames", [15, 200])
def test_size_samples_past_their_store_keep_the_size(size_frames):
    """A track with more size samples than are kept (a ring of the latest upright ones beside the first frames'),
    or with size_frames beyond the store, keeps a right size and never fails."""
    from wtrack.slots import MAX_SIZE_SAMPLES

    scene = make_scene([PersonSpec(1.72, (-1.5, 5.0), (1.5, 5.5), motion="walk")], MAX_SIZE_SAMPLES + 30,
                       layout="coco17", seed=3, noise_px=0.5)  # fmt: skip
    tracker = Tracker(scene.camera, TrackerConfig(size_frames=size_frames, confirm_frames=1), layout="coco17")
    for det in scene.frames:
        states = tracker.update(det)
    assert len(states) == 1 and abs(states[0].size / 1.72 - 1) < 0.03
    assert tracker.slots.size_count[tracker.slots.id >= 0][0] > MAX_SIZE_SAMPLES


def test_a_limb_locked_in_the_wrong_depth_is_recovered():
    """A crouching person's thigh knocked into the wrong depth (its hip extended, the knee keypoints then far outside
    the robust fit term, which no longer pulls them) stays wrong frame after frame; the recovery solve — the locked
    track solved again in a spare slot from the bent start's hips and knees with σ annealed — finds it again within
    a few frames and is kept because it explains the keypoints clearly better."""
    scene = make_scene([PersonSpec(1.70, (0.3, 4.5), (0.3, 4.5), motion="crouch", facing=-1.3)], 40, layout="body25",
                       seed=3)  # fmt: skip
    err = {}
    for on in (True, False):
        tr = Tracker(scene.camera, TrackerConfig(recover_locked=on, limb_checks=0), layout=scene.layout)
        hip = tr.skeleton.dof_names.index("l_hip.rx")
        out = []
        for f, det in enumerate(scene.frames):
            if f == 10:  # the thigh swung back and down, out of the solver's reach
                # (At 0.3 rad the wider scale prior, scale_prior_sd 1.0, let the thigh roll back unaided by frame 14.)
                s = tr.slots.live()[0]
                tr.slots.hist1[s, hip] = tr.slots.hist2[s, hip] = 0.5
            states = tr.update(_with_sizes(scene, det, f))
            out.append({scene.truth_ids[f][st.detection]: st for st in states if st.detection >= 0})
        rel, _, _ = _errors(scene, out)
        err[on] = np.mean(rel[0][16:]) * 1e3
        assert tr.ids_issued == 1
        assert (tr.recoveries >= 1) == on
    assert err[True] < 40.0 and err[False] > 2 * err[True], err


def test_people_seen_from_behind_are_sized_without_a_face():
    """Detectors give a face seen from behind no confidence: a person walking away shows ankles, hips, shoulders
    and ears but no eyes or nose. The ground-plane size then comes from the highest upright group seen (the ears),
    so two people of 1.55 and 1.92 m are sized within 4%, not left at the 1.70 m default."""
    persons = [PersonSpec(1.55, (-1.0, 4.0), (-1.0, 8.0), motion="walk"),
               PersonSpec(1.92, (1.2, 4.5), (1.2, 8.5), motion="walk", phase=1.0)]  # fmt: skip
    scene = make_scene(persons, 40, layout="coco17", noise_px=1.0, seed=7)
    face = [scene.skeleton.layouts["coco17"].index(n) for n in ("nose", "l_eye", "r_eye")]
    tr = Tracker(scene.camera, TrackerConfig(), layout="coco17")
    sizes = {}
    for f, det in enumerate(scene.frames):
        conf = det.confidence.copy()
        conf[:, face] = 0.0
        for s in tr.update(Detections(det.keypoints, conf, det.layout, index=f)):
            if s.detection >= 0:
                sizes[scene.truth_ids[f][s.detection]] = s.size
    assert sizes[0] == pytest.approx(1.55, rel=0.04) and sizes[1] == pytest.approx(1.92, rel=0.04), sizes


def test_a_person_first_seen_without_their_feet_is_sized_once_they_show():
    """A 1.52 m person walking away from the camera from 2.2 m, their feet below the image at first: the spawn
    cannot read a ground-plane size and starts from the population's 1.70 m (its first sample). The second sample,
    the first readable one, is taken whatever the fit's pose: at 1.70 m the fit of a shorter person bends to the
    image and never counts as upright, so waiting for an upright fit kept 1.70 m for good."""
    scene = make_scene([PersonSpec(1.52, (0.3, 2.2), (0.3, 6.0), motion="walk")], 90, layout="body25", noise_px=1.0,
                       seed=2)  # fmt: skip
    tr = Tracker(scene.camera, TrackerConfig(), layout="body25")
    sizes = [st[0].size for st in (tr.update(d) for d in scene.frames) if st]
    assert sizes[0] == pytest.approx(1.70, abs=0.01)  # the prior: no ground-plane size at the spawn
    assert sizes[-1] == pytest.approx(1.52, rel=0.04), sizes[-1]


def test_a_person_who_sits_down_at_once_is_sized_from_the_upright_frames():
    """Someone standing when first seen who sits down a few frames later: the ground-plane size is taken only from
    fits that stand upright, the first frames' too, so the sitting frames do not shrink them (they did when the
    first 15 frames were taken whatever the pose: 1.05 m for 1.62 on wtrack eval's squat scene)."""
    spec = dict(start=(0.3, 4.5), end=(0.3, 4.5), facing=-1.3)
    standing = make_scene([PersonSpec(1.75, motion="stand", **spec)], 6, layout="body25", noise_px=1.0, seed=8)
    sitting = make_scene([PersonSpec(1.75, motion="sit", **spec)], 40, layout="body25", noise_px=1.0, seed=9)
    sizes = {}
    for on in (True, False):
        tr = Tracker(standing.camera, TrackerConfig(size_upright=on), layout="body25")
        for f, det in enumerate(standing.frames + sitting.frames):
            states = tr.update(Detections(det.keypoints, det.confidence, det.layout, index=f))
        sizes[on] = states[0].size
    assert sizes[True] == pytest.approx(1.75, rel=0.04) and sizes[False] < 0.9 * 1.75, sizes


def test_segment_information_is_what_a_frame_tells_of_each_segment():
    """The information per frame of each segment scale (the solve's Gauss–Newton matrix at a perfect fit,
    marginalised over the pose): positive for every scale and nowhere else; the torso and the upper arm, long and
    seen from every heading, far above the hip width (a short segment whose length trades against a turn of the
    pelvis); no foot keypoints, no foot information; a tighter σ tells more (about σ⁻², less the priors' share)."""
    from wtrack.model import config_stature_prior, segment_information

    tr = Tracker(default_camera(), TrackerConfig(), layout="body25", device="cpu")
    scale = tr._scale_dofs

    def info(layout="body25", sigma_fraction=0.1):
        t = tr if layout == "body25" else Tracker(default_camera(), TrackerConfig(), layout=layout, device="cpu")
        out = segment_information(t.model, t.skeleton, layout, t.params, sigma_fraction, "cpu",
                                  config_stature_prior(t.skeleton, t.config))  # fmt: skip
        return {n[6:]: out[i] for i, n in enumerate(t.skeleton.dof_names) if n.startswith("scale.")}, out

    body, raw = info()
    assert np.all(raw[~scale] == 0) and np.all(raw[scale] > 0)
    assert body["torso"] > 10 * body["hips"] and body["upper_arm"] > 10 * body["hips"]
    assert info("coco17")[0]["foot"] < 0.01 < body["foot"]
    tight = info(sigma_fraction=0.05)[0]
    assert all(2.0 < tight[k] / body[k] <= 4.0 for k in body), (tight, body)


def _proportion_run(config: TrackerConfig, scene) -> tuple[dict[str, float], Tracker]:
    tracker = Tracker(scene.camera, config, layout=scene.layout)
    for det in scene.frames:
        states = tracker.update(det)
    names = tracker.skeleton.dof_names
    return {n: float(states[0].dof[names.index(n)]) for n in names if n.startswith("scale.")}, tracker


def test_narrow_shoulders_are_learnt_over_the_frames_that_show_them():
    """A walker coming toward the camera whose shoulder joints are 0.65 of the table's apart (as the Bandai and
    CMU salsa rigs) and whose shanks are 12% long: the segment lengths, estimated over the frames as evidence
    accumulates (``segment_memory``), come within 0.08 of the truth; with the fixed smoothness the shoulders stay
    near the first frames' fit, twisted in depth instead."""
    from wtrack.tracker import SEGMENT_WARMUP_FRAMES

    truth = {"scale.shoulders": -0.35, "scale.shank": 0.12}
    scene = make_scene([PersonSpec(1.70, (0.6, 9.0), (-0.6, 3.5), motion="walk", proportions=truth)], 150,
                       noise_px=2.0, seed=1)  # fmt: skip
    learnt, tracker = _proportion_run(TrackerConfig(), scene)
    fixed, _ = _proportion_run(TrackerConfig(segment_memory=0), scene)
    assert abs(learnt["scale.shoulders"] - truth["scale.shoulders"]) < 0.08, learnt
    assert abs(learnt["scale.shank"] - truth["scale.shank"]) < 0.08, learnt
    # With the fixed smoothness the shoulders stay wider than the estimate's tolerance (-0.25 with scale_prior_sd
    # 1.0, -0.12 with 0.6: the wider prior lets the first fits narrow them further).
    assert fixed["scale.shoulders"] - truth["scale.shoulders"] > 0.08, fixed
    # A walk is a typical pose: every fit counts once the track's first SEGMENT_WARMUP_FRAMES have settled it.
    assert tracker.slots.seg_frames[tracker.slots.live()[0]] >= 150 - SEGMENT_WARMUP_FRAMES - 5


def test_a_width_first_seen_side_on_is_learnt_once_the_person_faces_the_camera():
    """One track, narrow-shouldered (0.6 of the table's width): 80 frames crossing the view side-on, where the
    width cannot be seen, then walking toward the camera. Its frames count as ``width_evidence`` of a frame's
    evidence for the width, so 40 frames after the turn the estimate is within 0.1 of the truth (0.07-0.09 over
    four noise draws); counted fully (``width_evidence=1``) the side-on frames had fixed it, still 0.14-0.19 too
    wide."""
    truth = {"scale.shoulders": -0.4}
    scene = make_scene([PersonSpec(1.70, (-3.0, 7.0), (0.0, 7.0), last=79, motion="walk", proportions=truth),
                        PersonSpec(1.70, (0.0, 7.0), (0.0, 3.5), first=80, motion="walk", proportions=truth)],
                       120, noise_px=3.0, seed=1)  # fmt: skip
    width = {}
    for evidence in (TrackerConfig().width_evidence, 1.0):
        learnt, tracker = _proportion_run(TrackerConfig(width_evidence=evidence), scene)
        assert len(tracker.slots.live()) == 1  # one track throughout
        width[evidence] = learnt["scale.shoulders"]
    default = width[TrackerConfig().width_evidence]
    assert abs(default - truth["scale.shoulders"]) < 0.1, width
    assert width[1.0] - truth["scale.shoulders"] > 0.13, width
    assert width[1.0] - default > 0.05, width


def test_atypical_poses_hold_the_segment_lengths():
    """Fits whose pose the learned prior finds atypical (here: every pose, with the gate at zero) add no evidence
    and hold the segment lengths where the first fit put them."""
    truth = {"scale.shoulders": -0.35}
    scene = make_scene([PersonSpec(1.70, (0.6, 9.0), (-0.6, 3.5), motion="walk", proportions=truth)], 60,
                       noise_px=2.0, seed=1)  # fmt: skip
    tracker = Tracker(scene.camera, TrackerConfig(segment_pose_gate=1e-9), layout=scene.layout)
    first = None
    for det in scene.frames:
        states = tracker.update(det)
        if states and first is None:
            first = states[0].dof[tracker._scale_dofs].copy()
    assert tracker.slots.seg_frames[tracker.slots.live()[0]] == 0
    assert np.abs(states[0].dof[tracker._scale_dofs] - first).max() < 0.01


def test_the_stature_prior_keeps_the_segment_scales_from_growing_the_person():
    """One camera cannot check a person's stature against their limbs; the size carries it. Fitted freely the
    segment scales of a walker with the table's proportions grew the exported stature by 2% (noise lengthens short
    projected segments); ``stature_prior`` halves that, and the model holds its block (g·gᵀ on the scales)."""
    scene = make_scene([PersonSpec(1.70, (0.6, 9.0), (-0.6, 3.5), motion="walk")], 150, noise_px=4.0, seed=1)

    def grown(weight: float) -> float:
        tracker = Tracker(scene.camera, TrackerConfig(stature_prior=weight), layout=scene.layout)
        for det in scene.frames:
            states = tracker.update(det)
        g = tracker.skeleton.stature_gradient
        return float(g @ states[0].dof[tracker._scale_dofs]), tracker

    free, _ = grown(0.0)
    held, tracker = grown(10.0)
    assert free > 0.03 and held < 0.7 * free, (free, held)
    prec = tracker.model.arrays.prior_prec.numpy()
    scale = np.flatnonzero(tracker._scale_dofs)
    g = tracker.skeleton.stature_gradient
    np.testing.assert_allclose(prec[0][np.ix_(scale, scale)], 10.0 * np.outer(g, g), rtol=1e-5, atol=1e-6)


def test_a_limb_fitted_mirrored_in_depth_is_flipped_back_by_the_limb_checks():
    """A person waving with the right arm raised, half turned from the camera, whose forearm the fit holds mirrored
    in depth from frame 20 on (the track's state mirrored, as a solve that took the wrong sign keeps it): the
    periodic limb checks find the forearm again; without them the track keeps the mirrored one. (The mirror's margin
    depends on the wave's phase: it wins two checks in a row by frame 40 with the clavicles in the shoulders' scale, by
    frame 63 without, so the error is read from frame 70 on.)"""
    from wtrack.limbs import limb_chains, mirrored_limbs

    scene = make_scene([PersonSpec(1.75, (0.2, 4.5), (0.2, 4.5), motion="wave", facing=-0.6)], 90, layout="body25",
                       noise_px=1.0, seed=3)  # fmt: skip
    arm = [scene.skeleton.joint_index("r_elbow"), scene.skeleton.joint_index("r_wrist")]

    def arm_error(checks: int, corrupt: bool) -> tuple[float, int]:
        tr = Tracker(scene.camera, TrackerConfig(limb_checks=checks, output_filter=False), layout=scene.layout)
        errors = []
        for f, det in enumerate(scene.frames):
            if corrupt and f == 20:
                sl = tr.slots
                s = int(np.flatnonzero(sl.id >= 0)[0])
                for hist in (sl.hist1, sl.hist2):
                    alt, _ = mirrored_limbs(tr.skeleton, hist[s : s + 1], sl.size[s : s + 1], sl.base[s : s + 1],
                                            limb_chains(tr.skeleton))  # fmt: skip
                    hist[s] = alt[0, 4]  # limb 1 (the right arm): its lower segment mirrored
            for st in tr.update(det):
                if st.detection >= 0 and f >= 70:
                    gt = scene.truth_joints[f][scene.truth_ids[f][st.detection]]
                    est = st.joints_cam
                    errors.append(np.linalg.norm((est[arm] - est[0]) - (gt[arm] - gt[0]), axis=1).mean() * 1e3)
        return float(np.mean(errors)), tr.limb_flips

    (clean, _), (kept, _), (checked, flips) = arm_error(10, False), arm_error(0, True), arm_error(10, True)
    assert kept > clean + 50.0, (clean, kept)  # the test means something: the mirrored forearm stays far off
    assert checked < clean + 10.0 and flips >= 1, (clean, kept, checked, flips)


def test_a_mirrored_limb_is_taken_only_when_two_checks_in_a_row_find_it(monkeypatch):
    """One frame's energy is a weak witness of a limb's sign in depth (on wtrack eval a squatting person's thighs were
    taken mirrored on single wins): a (track, limb) pair's mirror must win LIMB_CONFIRM = 2 of its checks in a row.
    On the waving person whose forearm is held mirrored from frame 20, the first winning check only counts; the
    flip comes at the pair's next check, which with one win enough is where it would have come at once."""
    import wtrack.tracker as trk
    from wtrack.limbs import limb_chains, mirrored_limbs

    assert trk.LIMB_CONFIRM == 2
    scene = make_scene([PersonSpec(1.75, (0.2, 4.5), (0.2, 4.5), motion="wave", facing=-0.6)], 70, layout="body25",
                       noise_px=1.0, seed=3)  # fmt: skip

    def run() -> tuple[int, int | None]:
        """(first frame with a recorded single win, first frame with a flip)."""
        tr = Tracker(scene.camera, TrackerConfig(limb_checks=10, output_filter=False), layout=scene.layout)
        first_win = first_flip = None
        for f, det in enumerate(scene.frames):
            if f == 20:
                sl = tr.slots
                s = int(np.flatnonzero(sl.id >= 0)[0])
                for hist in (sl.hist1, sl.hist2):
                    alt, _ = mirrored_limbs(tr.skeleton, hist[s : s + 1], sl.size[s : s + 1], sl.base[s : s + 1],
                                            limb_chains(tr.skeleton))  # fmt: skip
                    hist[s] = alt[0, 4]
            tr.update(det)
            if first_win is None and any(v > 0 for v in tr._limb_wins.values()):
                first_win = f
            if first_flip is None and tr.limb_flips:
                first_flip = f
        return first_win, first_flip

    win, flip = run()
    assert win is not None and flip is not None and flip > win, (win, flip)
    monkeypatch.setattr(trk, "LIMB_CONFIRM", 1)
    win1, flip1 = run()
    assert win1 is None and flip1 == win, (win1, flip1, win)


def test_settled_tracks_run_fewer_iterations_than_new_or_returning_ones():
    """A track followed for ``SETTLED_AGE`` frames and seen in the last one solves with ``settled_iterations``; a new
    track, one in its first frames and one back after a missed frame keep the full count (0: uncapped)."""
    from wtrack.tracker import SETTLED_AGE

    persons = [
        PersonSpec(1.70, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2),
        PersonSpec(1.75, (-2.5, 6.0), (0.5, 6.0), motion="walk", first=12),
    ]
    scene = make_scene(persons, 24, layout="body25", noise_px=1.0, seed=5)
    tr = Tracker(scene.camera, TrackerConfig(settled_iterations=4), layout=scene.layout)
    caps, slots = [], []  # per frame: the cap of each slot solved for a track; the tracks' slots
    for f, det in enumerate(scene.frames):
        if f == 18:  # the standing person missed for one frame
            keep = [i for i, t in enumerate(scene.truth_ids[f]) if t != 0]
            det = Detections(det.keypoints[keep], det.confidence[keep], det.layout)
        tr.update(det)
        it = tr.data.inputs.iterations.numpy()
        solved = np.flatnonzero((tr.slots.id >= 0) & (tr.slots.time_since_update == 0))
        caps.append({int(s): int(it[s]) for s in solved})
        slots.append(set(solved.tolist()))
    (stand,) = slots[0]
    walker = next(iter(slots[12] - {stand}))
    assert [c[stand] for c in caps[:SETTLED_AGE]] == [0] * SETTLED_AGE  # still settling
    assert all(caps[f][stand] == 4 for f in range(SETTLED_AGE + 1, 18))
    assert stand not in caps[18] and caps[19][stand] == 0 and caps[20][stand] == 4  # back: full, then 4 again
    assert caps[12][walker] == 0 and caps[12 + SETTLED_AGE + 1][walker] == 4
    assert tr.ids_issued == 2
    tr = Tracker(scene.camera, TrackerConfig(settled_iterations=0), layout=scene.layout)
    for det in scene.frames[:10]:
        tr.update(det)
    assert not tr.data.inputs.iterations.numpy().any()
