"""Any articulated object: the hand skeleton and the documented robot arm through the same pipeline."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from wtrack import Detections, Tracker, TrackerConfig, load_skeleton
from wtrack.export import to_bvh, to_usd
from wtrack.record import Recording
from wtrack.synth import make_object_scene

ROBOT = Path(__file__).resolve().parents[1] / "examples" / "robot_arm.json"


def _track(skel, layout, scene, size):
    tr = Tracker(scene.camera, TrackerConfig(), skeleton=skel, layout=layout)
    rec = Recording.for_tracker(tr, scene.fps)
    errs, res, conf = [], [], []
    for f, det in enumerate(scene.frames):
        states = tr.update(Detections(det.keypoints, det.confidence, layout, size=np.array([size]), index=f))
        rec.add(f, states)
        for s in states:
            gt = scene.truth_joints[f][0]
            errs.append(np.linalg.norm((s.joints_cam - s.joints_cam[0]) - (gt - gt[0]), axis=1).mean())
            res.append(np.nanmean(s.residuals))
            conf.append(s.confidence)
    return np.array(errs), np.array(res), np.array(conf), tr, rec


TENTATIVE = TrackerConfig().confirm_frames - 1
"""A track's first frames, before it is confirmed, are not reported."""


def test_hand_tracks_within_ten_percent_of_hand_length():
    """A synthetic hand sequence (1.5 px noise) tracks with a mean joint error ≤ 10% of hand length."""
    skel = load_skeleton("hand21")
    assert skel.joint_count == 21 and len(skel.layouts["hand21"]) == 21
    scene = make_object_scene(skel, "hand21", 90, noise_px=1.5, seed=2)
    errs, _, _, tr, _ = _track(skel, "hand21", scene, skel.size_default)
    assert len(errs) == 90 - TENTATIVE and tr.ids_issued == 1
    assert errs.mean() <= 0.10 * skel.size_default


def test_documented_robot_arm_tracks():
    """The robot arm of docs/SKELETON_FORMAT.md tracks: one id, small reprojection error, bounded joint error."""
    skel = load_skeleton(ROBOT)
    scene = make_object_scene(skel, "arm8", 90, noise_px=1.0, seed=4)
    errs, res, conf, tr, _ = _track(skel, "arm8", scene, 1.0)
    assert tr.ids_issued == 1 and len(errs) == 90 - TENTATIVE
    assert np.nanmean(res) < 3.0 and conf.mean() > 0.9
    assert errs.mean() <= 0.15 * skel.size_default


@pytest.mark.parametrize("name,layout", [("hand21", "hand21"), (str(ROBOT), "arm8")])
def test_lengths_perturbed_by_15_percent_still_converge(name, layout):
    """Truth drawn with bone lengths perturbed by ±15% still converges to plausible motion (the paper's claim)."""
    skel = load_skeleton(name)
    gen = copy.deepcopy(skel)
    rng = np.random.default_rng(1)
    gen.bone_fraction = skel.bone_fraction * (1 + rng.uniform(-0.15, 0.15, skel.joint_count))[:, None]
    scene = make_object_scene(skel, layout, 90, noise_px=1.5, generator=gen, seed=2)
    errs, res, conf, tr, _ = _track(skel, layout, scene, skel.size_default)
    assert tr.ids_issued == 1 and np.all(np.isfinite(errs))
    assert np.nanmean(res) < 4.0 and conf.mean() > 0.85  # the 2D fit holds
    assert errs.mean() <= 0.30 * skel.size_default  # and the 3D motion stays plausible


@pytest.mark.parametrize("name,layout", [("hand21", "hand21"), (str(ROBOT), "arm8")])
def test_usd_and_bvh_export_other_skeletons(tmp_path, name, layout):
    """USD and BVH export work for non-human skeletons and give back the tracked joints."""
    from pxr import Usd, UsdGeom, UsdSkel

    skel = load_skeleton(name)
    scene = make_object_scene(skel, layout, 20, noise_px=1.0, seed=5)
    *_, rec = _track(skel, layout, scene, skel.size_default)
    stage = Usd.Stage.Open(str(to_usd(rec, tmp_path / "o.usda")))
    track = next(iter(rec.tracks.values()))
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(f"/World/Person_{track.id}")), Usd.TraverseInstanceProxies())
    q = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(f"/World/Person_{track.id}/Skeleton")))
    mats = q.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(10)))
    A, b = rec.stage_transform()
    want = rec.skeleton_pose(track)[0][track.frames.index(10)] @ A.T + b
    np.testing.assert_allclose([[m[3][0], m[3][1], m[3][2]] for m in mats], want, atol=1e-3)
    paths = to_bvh(rec, tmp_path / "bvh")
    text = paths[0].read_text()
    assert text.startswith("HIERARCHY") and f"Frames: {len(track.frames)}" in text
    assert f"ROOT {skel.joint_names[0]}" in text
