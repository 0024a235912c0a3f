"""Floor terms of the energy: feet stay out of the floor and on it, which pins people's distance."""

from __future__ import annotations

import dataclasses

import numpy as np

from wtrack import Tracker, TrackerConfig
from wtrack.model import contact_keypoints
from wtrack.synth import PersonSpec, make_scene

FLOOR_TOL_M = 0.03
NOISE_PX = 4.0


def _track(cfg, scene):
    """Per frame (after the first five): the tracked lowest foot point's height against the truth's [m], and the
    tracked root's depth [m]."""
    tr = Tracker(scene.camera, cfg, layout="body25")
    skel = tr.skeleton
    feet = [skel.joint_index(n) for n in ("l_ankle", "r_ankle", "l_toe_end", "r_toe_end")]
    low, depth = [], []
    for f, det in enumerate(scene.frames):
        states = tr.update(det)
        if not states:  # the track's tentative first frames are not reported
            continue
        (s,) = states
        truth = scene.camera.cam_to_world(scene.truth_joints[f][0])
        low.append(s.joints_world[feet, 2].min() - truth[feet, 2].min())
        depth.append(s.joints_cam[0, 2])
    return np.array(low[5:]), np.array(depth[5:])


def test_floor_contact_keeps_a_standing_person_on_the_floor_and_in_place():
    """A person standing still, seen with noisy keypoints: with the floor terms the lowest foot stays at the floor
    (within 3 cm of the truth in 80% of frames, against 11% without them; the synthetic person stands 1.7 cm into
    the floor). Under the undamped (paper's) motion prediction, with the segment lengths fixed by their first fits
    (``segment_memory=0``) the floor terms steady the distance along the viewing ray (over four noise draws 0.69
    times the jitter without them; one draw alone ranges 0.59-0.88); the segment lengths estimated over the frames
    steady it as much without the floor (std 49 → 32 mm over the draws), so the floor adds little on top, and with
    both the depth jitters about as much as with the floor alone (within 8%: 31.6 against 30.1 mm; 3% before the
    widths' frames counted as a fifth of a frame's evidence, ``width_evidence``, which lets the widths follow the
    noise more)."""
    scene = make_scene([PersonSpec(1.75, (0.8, 6.0), (0.8, 6.0), motion="stand", facing=-2.0)], 90, layout="body25",
                       noise_px=NOISE_PX, seed=5)  # fmt: skip
    low, _ = _track(TrackerConfig(), scene)
    low_off, _ = _track(TrackerConfig(w_floor=0.0, w_contact=0.0), scene)
    on_floor = np.mean(np.abs(low) < FLOOR_TOL_M)
    assert on_floor >= 0.8 and on_floor > 2 * np.mean(np.abs(low_off) < FLOOR_TOL_M)
    ratios, jitter, fixed_jitter = [], [], []
    for seed in (5, 1, 2, 3):
        scene = make_scene([PersonSpec(1.75, (0.8, 6.0), (0.8, 6.0), motion="stand", facing=-2.0)], 90,
                           layout="body25", noise_px=NOISE_PX, seed=seed)  # fmt: skip
        fixed = TrackerConfig(velocity_damping=1.0, segment_memory=0)
        _, depth = _track(fixed, scene)
        _, depth_off = _track(dataclasses.replace(fixed, w_floor=0.0, w_contact=0.0), scene)
        ratios.append(np.std(depth) / np.std(depth_off))
        fixed_jitter.append(np.std(depth))
        jitter.append(np.std(_track(TrackerConfig(velocity_damping=1.0), scene)[1]))
    assert np.mean(ratios) < 0.8 and max(ratios) < 1.0, ratios
    # "About as much": within 8% (31.6 against 30.1 mm with width_evidence 0.2, 30.2 with 1; one draw's std ranges
    # 28-37 mm).
    assert np.mean(jitter) <= 1.08 * np.mean(fixed_jitter), (jitter, fixed_jitter)


def test_no_foot_sinks_into_the_floor():
    """Feet pushed down by noisy detections do not go below the floor: with the penetration term, the lowest foot
    point is never more than 3 cm under the truth's."""
    scene = make_scene([PersonSpec(1.7, (-2.0, 5.0), (2.0, 5.5), motion="walk")], 60, layout="body25",
                       noise_px=NOISE_PX, seed=9)  # fmt: skip
    low, _ = _track(TrackerConfig(w_floor=2500.0), scene)
    assert low.min() > -FLOOR_TOL_M


def test_no_foot_below_the_floor_and_a_stance_foot_stays_put():
    """With a known floor, a standing person's feet (the layout's floor-contact keypoints: BODY_25's ankles)
    neither sink below the floor nor slide: with detector noise no contact keypoint goes 1 cm below its standing
    height, the lowest stays within 2 cm of it, and a planted foot moves < 1 cm per frame."""
    scene = make_scene([PersonSpec(1.70, (0.3, 4.5), (0.3, 4.5), motion="stand", facing=-1.2)], 40,
                       layout="body25", noise_px=2.0, seed=4)  # fmt: skip
    tr = Tracker(scene.camera, TrackerConfig(), layout=scene.layout)
    skel = tr.skeleton
    feet = np.flatnonzero(contact_keypoints(skel, scene.layout))
    assert len(feet) >= 2
    heights, positions = [], []
    for f, det in enumerate(scene.frames):
        states = tr.update(det)
        if f < 10:
            continue
        (s,) = states
        jp, jr = skel.forward_kinematics(s.dof, s.size, s.root_base)
        x = scene.camera.cam_to_world(skel.site_positions(jp, jr, s.size, skel.layout_sites(scene.layout)[feet]))
        slot = int(np.flatnonzero(tr.slots.id == s.id)[0])
        heights.append(x[:, 2] - tr.slots.kp_floor[slot, feet])
        positions.append(x)
    h = np.array(heights)
    assert h.min() > -0.01, h.min()
    assert np.abs(h.min(axis=1)).max() < 0.02, np.abs(h.min(axis=1)).max()
    step = np.linalg.norm(np.diff(np.array(positions), axis=0), axis=-1)  # [F-1, feet]
    assert np.median(step.min(axis=1)) < 0.01, np.median(step.min(axis=1))
