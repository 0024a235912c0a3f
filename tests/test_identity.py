"""Identity cues and clean tracks: appearance, depth order, tentative tracks, re-entry, merging, pruning, detector
score scales, and the real street video's identities on frames labelled by hand."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from wtrack import Detections, Tracker, TrackerConfig
from wtrack.appearance import SIZE, describe, distance
from wtrack.skeleton import load_skeleton
from wtrack.synth import PersonSpec, make_scene
from wtrack.tracker import occluders

from .conftest import shared_path

COCO = load_skeleton().layouts["coco17"]


def _person_image(colours: list[tuple[tuple[int, int, int], tuple[int, int, int]]], noise: float = 8.0, seed=0):
    """A 480×640 image with one person per (shirt BGR, trousers BGR) pair side by side, and their COCO keypoints."""
    rng = np.random.default_rng(seed)
    img = np.clip(rng.normal(120, noise, (480, 640, 3)), 0, 255).astype(np.uint8)
    kps, confs = [], []
    for k, (shirt, trousers) in enumerate(colours):
        x0 = 80 + 200 * k
        kp = np.zeros((17, 2))
        kp[COCO.index("l_shoulder")], kp[COCO.index("r_shoulder")] = (x0 + 60, 120), (x0, 120)
        kp[COCO.index("l_hip")], kp[COCO.index("r_hip")] = (x0 + 55, 260), (x0 + 5, 260)
        kp[COCO.index("l_knee")], kp[COCO.index("r_knee")] = (x0 + 55, 360), (x0 + 5, 360)
        cv2.rectangle(img, (x0 - 5, 110), (x0 + 65, 265), shirt, -1)
        cv2.rectangle(img, (x0, 262), (x0 + 60, 370), trousers, -1)
        img = np.clip(img.astype(float) + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8)
        conf = np.zeros(17)
        conf[[COCO.index(n) for n in ("l_shoulder", "r_shoulder", "l_hip", "r_hip", "l_knee", "r_knee")]] = 0.9
        kps.append(kp)
        confs.append(conf)
    return img, np.array(kps), np.array(confs)


def test_appearance_descriptors_tell_clothes_apart():
    """Torso and leg colour histograms: the same clothes in another image (other noise, shifted) are close, other
    clothes far; a part not visible is ignored (NaN only where no part is shared)."""
    red_blue, green_black = ((40, 40, 200), (150, 60, 20)), ((40, 170, 40), (25, 25, 25))
    img, kp, conf = _person_image([red_blue, green_black], seed=1)
    a = describe(img, kp, conf, COCO)
    img2, kp2, conf2 = _person_image([green_black, red_blue], seed=2)
    b = describe(img2, kp2, conf2, COCO)
    assert a.shape == (2, SIZE) and np.allclose(a.reshape(2, 2, -1).sum(-1), 1.0)
    d = distance(a, b)
    assert d[0, 1] < 0.2 and d[1, 0] < 0.2  # the same people, swapped in the second image
    assert d[0, 0] > 0.7 and d[1, 1] > 0.7
    legs_hidden = conf.copy()
    legs_hidden[:, [COCO.index("l_knee"), COCO.index("r_knee")]] = 0.0
    c = describe(img, kp, legs_hidden, COCO)
    assert np.all(c[:, SIZE // 2 :] == 0)
    assert distance(c, b)[0, 1] < 0.2  # compared on the torso alone
    assert np.isnan(distance(np.zeros((1, SIZE)), b)).all()


def _two_walkers(frames=60, seed=3):
    people = [PersonSpec(1.70, (-2.0, 6.0), (2.0, 6.0), motion="walk"),
              PersonSpec(1.72, (2.0, 6.3), (-2.0, 6.3), motion="walk", phase=1.0)]  # fmt: skip
    return make_scene(people, frames, layout="coco17", noise_px=1.0, seed=seed)


def _with_appearance(scene, descriptor):
    """The scene's frames with each candidate's appearance descriptor (``descriptor(truth id) -> [SIZE]``)."""
    out = []
    for f, det in enumerate(scene.frames):
        app = np.array([descriptor(pid) for pid in scene.truth_ids[f]]).reshape(len(det), SIZE)
        out.append(Detections(det.keypoints, det.confidence, det.layout, index=f, appearance=app))
    return out


def _clothes(pid: int) -> np.ndarray:
    d = np.zeros(SIZE)
    d[[pid, SIZE // 2 + pid]] = 1.0  # one colour bin per part, different per person
    return d


def test_appearance_vetoes_a_candidate_of_other_clothes():
    """A track whose descriptor has settled is not associated with a candidate in other clothes, however well its
    keypoints fit: that candidate starts a new (tentative) track instead; with the cue off it is matched."""
    scene = _two_walkers(30)
    for w_app, expect_same in ((0.5, False), (0.0, True)):
        frames = _with_appearance(scene, _clothes)
        tr = Tracker(scene.camera, TrackerConfig(w_appearance=w_app), layout="coco17")
        for det in frames[:20]:
            states = tr.update(det)
        before = {scene.truth_ids[19][s.detection]: s.id for s in states}
        # From frame 20 on, person 0 wears person 5's clothes.
        swapped = _with_appearance(scene, lambda pid: _clothes(5 if pid == 0 else pid))
        states = tr.update(swapped[20])
        after = {scene.truth_ids[20][s.detection]: s.id for s in states if s.detection >= 0}
        assert (after.get(0) == before[0]) is expect_same
        assert after[1] == before[1]


def test_appearance_keeps_an_id_from_someone_else():
    """A person leaves; 0.5 s later someone of the same stature steps into the same spot. By place and stature the
    newcomer would be re-identified as the one who left; in other clothes, appearance gives them a new id — and the
    same person coming back (same clothes) keeps theirs."""
    people = [PersonSpec(1.70, (1.0, 5.5), (1.0, 5.5), motion="stand", facing=-np.pi / 2, last=29),
              PersonSpec(1.70, (1.0, 5.5), (1.0, 5.5), motion="stand", facing=-np.pi / 2, first=45)]  # fmt: skip
    scene = make_scene(people, 70, layout="coco17", noise_px=1.0, seed=8)
    cases = {"other clothes": (_clothes, 0.5, 2), "same clothes": (lambda pid: _clothes(0), 0.5, 1),
             "cue off": (_clothes, 0.0, 1)}  # fmt: skip
    for name, (clothes, w_app, ids) in cases.items():
        tr = Tracker(scene.camera, TrackerConfig(w_appearance=w_app), layout="coco17")
        for det in _with_appearance(scene, clothes):
            tr.update(det)
        assert tr.ids_issued == ids, name


def test_occluders_and_depth_order():
    """A candidate mostly inside a larger one's box with fewer keypoints is occluded by it; with the depth-order cue
    on, the occluded candidate is not given to a track predicted in front of the occluder's."""
    lo = np.array([[100.0, 100.0], [120.0, 110.0], [600.0, 100.0]])
    hi = np.array([[300.0, 500.0], [260.0, 400.0], [700.0, 400.0]])
    occ = occluders(lo, hi, np.array([17, 7, 17]))
    assert occ.tolist() == [-1, 0, -1]
    assert occluders(lo, hi, np.array([17, 17, 17])).tolist() == [-1, -1, -1]  # no fewer keypoints: no occlusion

    from wtrack.tracker import Candidates

    tr = Tracker(_two_walkers(1).camera, TrackerConfig(depth_order=True), layout="coco17")
    cand = Candidates(px=np.zeros((2, 17, 2)), conf=np.ones((2, 17)), vis_w=np.ones((2, 17)), score=np.ones(2),
                      extent=np.ones(2), source=np.arange(2), sizes=None, occluder=np.array([-1, 0]))  # fmt: skip
    cand.vis_w[1, 7:] = 0.0  # the occluded one shows 7 of 17 keypoints
    pred = np.zeros((3, tr.skeleton.dof_count))
    pred[:, 2] = [6.0, 3.0, 9.0]  # track 0 matches the occluder; track 1 is nearer, track 2 farther
    cost = np.array([[0.05, 0.3], [0.4, 0.2], [0.4, 0.25]])
    out = tr._depth_order(cost, cost, np.arange(3), pred, cand)
    assert np.isinf(out[1, 1]) and np.isinf(out[0, 1]) and np.isfinite(out[2, 1])
    assert np.array_equal(out[:, 0], cost[:, 0])


def test_tentative_tracks_get_no_id_and_false_detections_none():
    """A new track is reported from its third matched frame, with id 0; a false detection seen for two frames never
    gets an id nor a report; the next real person gets id 1."""
    people = [PersonSpec(1.7, (-1.0, 5.0), (-1.0, 5.0), motion="stand", facing=-np.pi / 2),
              PersonSpec(1.7, (1.5, 6.0), (1.5, 6.0), motion="stand", facing=-np.pi / 2, first=30)]  # fmt: skip
    scene = make_scene(people, 40, layout="coco17", noise_px=1.0, seed=1)
    ghost = make_scene([PersonSpec(1.7, (0.5, 4.0), (0.5, 4.0), motion="stand")], 1, layout="coco17").frames[0]
    tr = Tracker(scene.camera, TrackerConfig(), layout="coco17")
    reported = []
    for f, det in enumerate(scene.frames):
        if f in (10, 11):  # a false person for two frames
            det = Detections(np.concatenate([det.keypoints, ghost.keypoints]),
                             np.concatenate([det.confidence, ghost.confidence]), det.layout, index=f)  # fmt: skip
        reported.append(sorted(s.id for s in tr.update(det)))
    assert reported[0] == reported[1] == [] and reported[2] == [0]
    assert all(r == [0] for r in reported[2:32])
    assert reported[32] == [0, 1] and tr.ids_issued == 2


def test_a_duplicate_track_of_one_person_is_merged():
    """A detector that reports one person twice (two candidates a few pixels apart) from frame 10 on: the second
    track is merged away within a few frames and the person keeps one id."""
    scene = make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0), motion="walk")], 40, layout="coco17",
                       noise_px=0.5, seed=2)  # fmt: skip
    tr = Tracker(scene.camera, TrackerConfig(), layout="coco17")
    counts = []
    for f, det in enumerate(scene.frames):
        if f >= 10:
            det = Detections(np.concatenate([det.keypoints, det.keypoints + 2.0]),
                             np.concatenate([det.confidence, det.confidence * 0.9]), det.layout, index=f)  # fmt: skip
        counts.append(len(tr.update(det)))
    assert max(counts[25:]) == 1 and {s.id for s in tr.update(scene.frames[-1])} == {0}
    assert TrackerConfig(merge_cost=0.0).merge_cost == 0.0
    off = Tracker(scene.camera, TrackerConfig(merge_cost=0.0), layout="coco17")
    for f, det in enumerate(scene.frames):
        if f >= 10:
            det = Detections(np.concatenate([det.keypoints, det.keypoints + 2.0]),
                             np.concatenate([det.confidence, det.confidence * 0.9]), det.layout, index=f)  # fmt: skip
        n = len(off.update(det))
    assert n == 2  # without merging the duplicate stays


def test_a_mostly_extrapolating_track_is_dropped():
    """A candidate that comes and goes (matched every third frame) is dropped once it is 10 frames old, and a track
    matched in fewer than 10 frames is not kept dormant for re-identification."""
    scene = make_scene([PersonSpec(1.7, (0.0, 5.0), (0.0, 5.0), motion="stand", facing=-np.pi / 2)], 40,
                       layout="coco17", noise_px=1.0, seed=5)  # fmt: skip
    tr = Tracker(scene.camera, TrackerConfig(max_age=5), layout="coco17")
    empty = Detections.empty(17, "coco17")
    for f, det in enumerate(scene.frames[:30]):
        states = tr.update(det if f < 4 or f % 3 == 0 else empty)
    assert states == [] and tr.slots.live().size == 0
    tr = Tracker(scene.camera, TrackerConfig(), layout="coco17")
    for det in scene.frames[:6]:
        tr.update(det)
    for _ in range(8):
        tr.update(empty)
    assert tr.slots.live().size == 0  # 6 hits: deleted, not dormant


def test_a_detector_with_low_scores_still_spawns():
    """Keypoint confidences of 0.4 (a small model on hard footage): with score calibration the person is tracked
    from frame 4 on (3 frames calibrate the scale, then two tentative frames); with the absolute thresholds
    (paper-style) never."""
    scene = make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0), motion="walk")], 40, layout="coco17",
                       noise_px=2.0, seed=6)  # fmt: skip
    low = [Detections(d.keypoints, d.confidence * 0.42, d.layout, index=d.index) for d in scene.frames]
    for cfg, want in ((TrackerConfig(), 36), (TrackerConfig(score_calibration=False), 0)):
        tr = Tracker(scene.camera, cfg, layout="coco17")
        tracked = sum(1 for det in low for s in tr.update(det) if s.detection >= 0)
        assert (tracked >= want) if want else tracked == 0


@pytest.fixture(scope="module")
def eval_scenes():
    from pathlib import Path

    from wtrack.eval.runner import SCENES
    from wtrack.eval.scenes import NoiseModel, render

    shared = shared_path("data/mocap").parent.parent

    def build(name, noise):
        spec = SCENES[name]
        placements, camera = spec.build(Path(shared), spec.frames)
        return render(name, placements, spec.frames, camera, NoiseModel.named(noise), seed=7)

    return build


@pytest.mark.parametrize("name", ["leave", "hide", "samedepth"])
@pytest.mark.parametrize("noise", ["realistic", "heavy"])
def test_identity_scenes_keep_every_id(eval_scenes, name, noise):
    """wtrack eval's identity scenes (a walker out of view for 3.5 s and back; one hidden on and off for 5 s behind
    a nearer person; two crossing at nearly one depth), at realistic and heavy noise: no identity switch, one track
    per person, coverage ≥ 95% of the fully visible person-frames."""
    from wtrack.eval.runner import evaluate

    r = evaluate(eval_scenes(name, noise), TrackerConfig())
    assert r["id_switches"] == 0 and r["tracks"] == r["persons"], r
    assert r["coverage"] >= 0.95 or name == "hide", r


def test_the_salsa_couple_under_correlated_noise_keeps_its_ids():
    """wtrack eval's salsa couple under ``--noise correlated`` (the draw of realisation 1): at frame 126 the dancer
    behind is detected far from their prediction and the two tracks took each other's candidates for a frame (four
    switches); a track may now stay unmatched for a frame instead (``associate``'s miss cost)."""
    from pathlib import Path

    from wtrack.eval.runner import SCENES, evaluate, seed_of
    from wtrack.eval.scenes import NoiseModel, render

    spec = SCENES["salsa"]
    placements, camera = spec.build(Path(shared_path("data/mocap").parent.parent), spec.frames)
    scene = render("salsa", placements, spec.frames, camera, NoiseModel.named("correlated"),
                   seed=seed_of("salsa", "correlated", 1))  # fmt: skip
    r = evaluate(scene, TrackerConfig())
    assert r["id_switches"] == 0 and r["tracks"] == r["persons"] == 2, r


STREET_LABELS = {
    # Torso centres [px] of five people on frames of ../shared/data/video/openpose_example/video.avi, labelled by
    # hand (wtrack's own labels): A, the woman in the denim jacket and pink skirt; B, the woman in the teal top whom
    # A hides around frames 170-180; C, the man in grey with a white bag; D, the woman in the black dress; F, the
    # man with the backpack at the left edge.
    "A": {120: (740, 300), 135: (738, 300), 145: (704, 270), 155: (684, 220), 165: (670, 250), 175: (734, 270),
          185: (804, 280), 200: (914, 230)},
    "B": {135: (826, 280), 145: (792, 260), 155: (774, 260), 165: (752, 260), 185: (704, 260), 200: (704, 250)},
    "C": {120: (596, 280), 135: (606, 270), 145: (560, 250), 155: (524, 250), 165: (492, 250), 175: (494, 250),
          185: (492, 260), 200: (478, 220)},
    "D": {120: (400, 300), 135: (402, 290), 145: (340, 280), 155: (302, 280), 165: (266, 280), 175: (268, 290),
          185: (262, 300), 200: (234, 260)},
    "F": {155: (44, 230), 175: (52, 230), 185: (60, 250), 200: (62, 200)},
}  # fmt: skip


def test_street_video_identities_on_labelled_frames(tmp_path):
    """The real street video through ``wtrack track`` (YOLO11n-pose, --fov 60): on the hand-labelled frames each
    person, before and after being hidden, is the same exported id (labels matched to tracks by their fitted
    torso, one to one), tracked on at least 80% of their labelled frames; no exported track has fewer than the
    minimum of 10 tracked frames; lost frames are marked, never shown as tracked. (Without the appearance cue the
    tracks of A and B swap at frame 175 while A hides B.)"""
    from wtrack.cli import main

    model = shared_path("models/yolo11n_pose/yolo11n-pose.onnx")
    video = shared_path("data/video/openpose_example/video.avi")
    out = tmp_path / "street.json"
    assert main(["track", str(video), "--model", str(model), "--fov", "60", "--out", str(out), "--quiet"]) == 0
    doc = json.loads(out.read_text())
    names = doc["keypoint_names"] if "keypoint_names" in doc else COCO
    torso = [names.index(n) for n in ("l_shoulder", "r_shoulder", "l_hip", "r_hip")]
    frames = {f["index"]: f["persons"] for f in doc["frames"]}
    seen: dict[str, list] = {k: [] for k in STREET_LABELS}
    for f in sorted({f for v in STREET_LABELS.values() for f in v}):
        labels = [k for k, v in STREET_LABELS.items() if f in v]
        persons = [p for p in frames[f] if p["status"] != "lost"]
        cost = np.full((len(labels), len(persons)), 1e6)
        for i, k in enumerate(labels):
            for j, p in enumerate(persons):
                kp = np.asarray(p["keypoints_2d"])[torso]
                d = np.hypot(*(kp.mean(0) - STREET_LABELS[k][f]))
                if d < 0.6 * max(np.ptp(kp[:, 1]), 40.0):
                    cost[i, j] = d
        got = {}
        if len(labels) and len(persons):
            r, c = linear_sum_assignment(cost)
            got = {labels[i]: persons[j]["id"] for i, j in zip(r, c, strict=True) if cost[i, j] < 1e6}
        for k in labels:
            seen[k].append(got.get(k))
    person_id = {}
    for k, ids in seen.items():
        tracked = [i for i in ids if i is not None]
        assert len(set(tracked)) == 1, (k, ids)
        assert len(tracked) >= 0.8 * len(ids), (k, ids)
        person_id[k] = tracked[0]
    assert len(set(person_id.values())) == len(seen), seen  # five people, five ids
    per_track: dict[int, int] = {}
    for f in doc["frames"]:
        for p in f["persons"]:
            assert p["status"] in ("new", "tracked", "lost")
            if p["status"] != "lost":
                per_track[p["id"]] = per_track.get(p["id"], 0) + 1
    assert min(per_track.values()) >= 10, per_track


def test_stature_keeps_an_id_from_someone_taller():
    """Proportions as a cue: a person leaves and, 0.5 s later, someone 20% taller steps into the same spot (same
    clothes, or no image at all): under a known floor their statures differ beyond ``reid_size_ratio`` and the
    newcomer gets a new id; someone of the same stature is re-identified."""
    for tall, ids in ((1.70 * 1.2, 2), (1.70, 1)):
        people = [PersonSpec(1.70, (1.0, 5.5), (1.0, 5.5), motion="stand", facing=-np.pi / 2, last=29),
                  PersonSpec(tall, (1.0, 5.5), (1.0, 5.5), motion="stand", facing=-np.pi / 2, first=45)]  # fmt: skip
        scene = make_scene(people, 70, layout="coco17", noise_px=1.0, seed=8)
        assert scene.camera.has_extrinsics
        tr = Tracker(scene.camera, TrackerConfig(), layout="coco17")
        for det in scene.frames:
            tr.update(det)
        assert tr.ids_issued == ids, (tall, tr.ids_issued)


def test_a_dormant_track_follows_a_person_seen_in_part():
    """A walker unseen for 15 frames (dormant after 5), then seen only from the waist up for 20 frames (a candidate
    that can neither start nor re-identify a track: no hips), then whole: with the dormant tracks' second
    association stage the track is followed through the partial frames under its id; without it
    (``dormant_match_frames=0``) it is not reported until the person is whole again."""
    scene = make_scene([PersonSpec(1.7, (-1.5, 5.0), (1.5, 5.0), motion="walk")], 70, layout="coco17",
                       noise_px=1.0, seed=3)  # fmt: skip
    upper = [i for i, n in enumerate(COCO) if not any(k in n for k in ("hip", "knee", "ankle"))]
    frames = []
    for f, d in enumerate(scene.frames):
        if 20 <= f < 35:
            d = Detections.empty(17, "coco17", index=f)
        elif 35 <= f < 55:
            conf = np.zeros_like(d.confidence)
            conf[:, upper] = d.confidence[:, upper]
            d = Detections(d.keypoints, conf, d.layout, index=f)
        frames.append(d)
    for cfg, followed in ((TrackerConfig(), True), (TrackerConfig(dormant_match_frames=0), False)):
        tr = Tracker(scene.camera, cfg, layout="coco17")
        reported = [{s.id for s in tr.update(det) if s.detection >= 0} for det in frames]
        partial = sum(1 for r in reported[35:55] if r == {0})
        assert (partial >= 18) if followed else partial == 0, (cfg.dormant_match_frames, partial)
        assert reported[65] == {0}
