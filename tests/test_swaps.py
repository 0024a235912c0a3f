"""Left/right limb swaps of a detection undone against the track's prediction (wtrack.swaps)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from wtrack import Tracker, TrackerConfig
from wtrack.offline import ObservationLog
from wtrack.skeleton import load_skeleton
from wtrack.swaps import SWAP_RUN, apply_swaps, find_swaps, side_groups
from wtrack.synth import PersonSpec, make_scene

NAMES = list(load_skeleton().layouts["body25"])
GROUPS = side_groups(NAMES)
ARM, LEG = 0, 1


def _swap(kps: np.ndarray, conf: np.ndarray, group: int) -> tuple[np.ndarray, np.ndarray]:
    kps, conf = kps.copy(), conf.copy()
    apply_swaps(kps[None], conf[None], np.eye(len(GROUPS), dtype=bool)[group][None], GROUPS)
    return kps, conf


def test_side_groups_pair_each_limb_of_body25():
    names = [[(NAMES[a], NAMES[b]) for a, b in g] for g in GROUPS]
    assert ("l_wrist", "r_wrist") in names[ARM] and ("l_shoulder", "r_shoulder") in names[ARM]
    assert ("l_ankle", "r_ankle") in names[LEG] and ("l_heel", "r_heel") in names[LEG]
    assert ("l_ear", "r_ear") in names[2]
    assert len(side_groups(["root", "joint1", "joint2"])) == 0  # a robot arm: nothing to swap


def test_a_swapped_arm_pair_is_found_and_a_close_or_overlapping_one_is_not():
    scene = make_scene([PersonSpec(1.75, (0.0, 4.0), (0.0, 4.0), motion="wave", facing=-np.pi / 2)], 1, seed=1)
    kp, conf = scene.frames[0].keypoints[0], scene.frames[0].confidence[0]
    extent = np.ptp(kp[conf > 0, 1])
    swapped_kp, swapped_conf = _swap(kp, conf, ARM)
    rng = np.random.default_rng(0)
    noisy = kp + rng.normal(0.0, 0.005 * extent, kp.shape)
    overlap = kp.copy()  # seen from the side: the left and right arm project alike
    for a, b in GROUPS[ARM]:
        overlap[a] = overlap[b] = 0.5 * (kp[a] + kp[b])
    obs = np.stack([swapped_kp, noisy, overlap, _swap(overlap, conf, ARM)[0]])
    w = np.stack([swapped_conf, conf, conf, conf])
    found = find_swaps(obs, w, np.repeat(kp[None], 4, 0), np.full(4, extent), GROUPS)
    assert found.tolist() == [[True, False, False], [False, False, False], [False, False, False], [False] * 3]
    apply_swaps(obs[:1], w[:1], found[:1], GROUPS)
    np.testing.assert_array_equal(obs[0], kp)


def _waver(frames: int):
    person = PersonSpec(1.75, (0.2, 4.0), (-0.2, 4.0), motion="wave", facing=-np.pi / 2)
    return make_scene([person], frames, noise_px=1.0, seed=7)


def _track(scene, frames, config: TrackerConfig):
    tr = Tracker(scene.camera, config.replace(fps=scene.fps), layout=scene.layout)
    tr.observation_log = ObservationLog()
    joints = []
    for det in frames:
        states = tr.update(det)
        joints.append(states[0].joints_cam if states else np.full((tr.skeleton.joint_count, 3), np.nan))
    return np.array(joints), tr


def _with_swaps(scene, swaps: dict[int, int]):
    frames = []
    for f, det in enumerate(scene.frames):
        if f in swaps:
            kp, conf = _swap(det.keypoints[0], det.confidence[0], swaps[f])
            det = replace(det, keypoints=kp[None], confidence=conf[None])
        frames.append(det)
    return frames


def test_one_frame_swaps_of_a_detector_do_not_reach_the_fit():
    """Arm and leg swaps in single frames (and two in a row): undone, the fit is the one of the clean detections;
    taken as they come (undo_swaps off), the fit follows them by more than 5 cm."""
    scene = _waver(60)
    swaps = {20: ARM, 30: ARM, 38: LEG, 46: ARM, 47: ARM}
    clean, _ = _track(scene, scene.frames, TrackerConfig())
    undone, _ = _track(scene, _with_swaps(scene, swaps), TrackerConfig())
    taken, _ = _track(scene, _with_swaps(scene, swaps), TrackerConfig(undo_swaps=False))
    np.testing.assert_allclose(undone, clean, atol=1e-6)
    assert np.nanmax(np.linalg.norm(taken - clean, axis=-1)) > 0.05


def test_a_persistent_swap_is_taken_after_a_few_frames():
    """A swap that stays (a person who really turned, or a detector that labels this person so) is undone for
    SWAP_RUN frames, then taken as it comes."""
    scene = _waver(50)
    start = 25
    _, tr = _track(scene, _with_swaps(scene, dict.fromkeys(range(start, 50), ARM)), TrackerConfig())
    log = tr.observation_log.obs
    tid = next(iter({k[0] for k in log}))
    l_wrist, r_wrist = NAMES.index("l_wrist"), NAMES.index("r_wrist")

    def undone(f: int) -> bool:  # the fit saw the detection's left wrist where the clean one has it
        obs = log[(tid, f)][0]
        return bool(np.linalg.norm(obs[l_wrist] - scene.frames[f].keypoints[0][l_wrist])
                    < np.linalg.norm(obs[l_wrist] - scene.frames[f].keypoints[0][r_wrist]))  # fmt: skip

    assert [undone(f) for f in range(start - 2, start + SWAP_RUN + 3)] == [True] * (SWAP_RUN + 2) + [False] * 3


def test_swap_checks_leave_a_clean_sequence_alone():
    """No false swap on a clean sequence (1 px of noise): the fit is the same with the checks as without."""
    scene = _waver(40)
    with_checks, _ = _track(scene, scene.frames, TrackerConfig())
    without, _ = _track(scene, scene.frames, TrackerConfig(undo_swaps=False))
    np.testing.assert_allclose(with_checks, without, atol=1e-6)
