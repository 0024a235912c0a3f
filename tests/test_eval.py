"""Evaluation: metrics on hand-made cases, the BVH reader, and a small mocap evaluation (CI's version)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from wtrack.eval.metrics import SequenceScorer, mpjpe, pa_mpjpe
from wtrack.skeleton import load_skeleton

from .conftest import shared_path

J = 6


def _person(seed=0):
    return np.random.default_rng(seed).normal(0, 0.3, (J, 3)) + [0, 0, 4.0]


def _state(track_id, joints, detection=0, size=1.7):
    return SimpleNamespace(id=track_id, joints_cam=joints, detection=detection, size=size, height=size)


def test_zero_error_for_the_truth():
    """The truth scores zero on every accuracy metric."""
    sc = SequenceScorer(joints=list(range(J)), bones=[(0, 1), (1, 2)], sizes={0: 1.7})
    for f in range(5):
        gt = _person() + [0.01 * f, 0, 0]
        sc.add(f, {0: gt}, [0], {0}, [_state(7, gt.copy())])
    s = sc.summary()
    for k in ("mpjpe_mm", "pa_mpjpe_mm", "abs_mpjpe_mm", "root_mm", "accel_mm_per_frame2", "bone_mm", "height_mm"):
        assert s[k] == pytest.approx(0.0, abs=1e-9), k
    assert s["coverage"] == 1.0 and s["id_switches"] == 0 and s["false_track_rate"] == 0.0


def test_known_offsets_give_known_errors():
    """A rigid offset moves only the root error; one joint moved by 12 mm adds 12/J mm of MPJPE."""
    gt = _person()
    shifted = gt + [0.03, -0.04, 0.0]  # 50 mm
    assert mpjpe(shifted, gt) == pytest.approx(0.0, abs=1e-12)
    sc = SequenceScorer(joints=list(range(J)))
    sc.add(0, {0: gt}, [0], {0}, [_state(1, shifted)])
    s = sc.summary()
    assert s["root_mm"] == pytest.approx(50.0) and s["abs_mpjpe_mm"] == pytest.approx(50.0)
    one = gt.copy()
    one[3, 0] += 0.012
    assert mpjpe(one, gt) * 1e3 == pytest.approx(12.0 / J)
    rot = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert pa_mpjpe(2.0 * gt @ rot.T + 1.0, gt) == pytest.approx(0.0, abs=1e-9)  # similarity removed


def test_identity_switch_counted_once_and_coverage():
    """A person whose track id changes once counts one switch; a missed visible frame lowers coverage."""
    sc = SequenceScorer(joints=list(range(J)))
    gt = _person()
    for f in range(10):
        states = [] if f == 9 else [_state(1 if f < 5 else 2, gt)]
        sc.add(f, {0: gt}, [0], {0}, states)
    s = sc.summary()
    assert s["id_switches"] == 1
    assert s["coverage"] == pytest.approx(0.9)
    assert s["tracks"] == 2


def test_false_tracks_are_counted():
    """A track on a false-positive candidate (truth id -1) counts as a false track."""
    sc = SequenceScorer(joints=list(range(J)))
    gt = _person()
    sc.add(0, {0: gt}, [0, -1], {0}, [_state(1, gt, 0), _state(2, gt, 1)])
    assert sc.summary()["false_track_rate"] == pytest.approx(0.5)


def test_bvh_reader_units_and_axes():
    """CMU (metres and CMU units) and Bandai (cm) clips read with their units detected, standing on the floor."""
    from wtrack.eval.mocap import load_clip

    for rel, unit in (("cmu_bvh11_subject131/scaled_131_01.bvh", "m"), ("cmu_bvh11_subject131/131_01.bvh", "cmu"),
                      ("bandai_namco_ccbync/dataset-1_walk_normal_001.bvh", "cm")):  # fmt: skip
        clip = load_clip(shared_path("data/mocap/" + rel))
        assert clip.unit == unit
        assert 1.2 < clip.stature < 2.1
        head = clip.joints[:, 4, 2]
        # The floor: every frame's lowest joint within a few mm of z = 0 (a low percentile, not the minimum).
        lowest = np.nanmin(clip.joints[..., 2], axis=1)
        assert np.percentile(lowest, 2.0) == pytest.approx(0.0, abs=1e-9) and lowest.min() > -0.02
        assert np.median(head) > 1.0  # upright, Z up
        assert clip.fps == 30.0


def test_bvh_reader_rejects_malformed(tmp_path):
    """A truncated BVH is a ValueError naming the file."""
    from wtrack.eval.bvh import read_bvh

    p = tmp_path / "bad.bvh"
    p.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition "
                 "Zrotation Xrotation Yrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.03\n0 0 0 0 0 0\n")  # fmt: skip
    with pytest.raises(ValueError, match="bad.bvh: malformed BVH"):
        read_bvh(p)


def test_small_mocap_evaluation():
    """CI's evaluation: a real walk at realistic noise is tracked by one id, fully covered, within bounds."""
    from wtrack.eval.runner import CONFIGS, SCENES, evaluate
    from wtrack.eval.scenes import NoiseModel, render

    shared = shared_path("data/mocap").parent.parent
    placements, camera = SCENES["walk"].build(shared, 90)
    scene = render("walk", placements, 90, camera, NoiseModel.named("realistic"), seed=3)
    res = evaluate(scene, CONFIGS["default"]())
    assert res["persons"] == 1 and res["tracks"] == 1 and res["id_switches"] == 0
    assert res["coverage"] >= 0.95
    assert res["mpjpe_mm"] < 120 and res["pa_mpjpe_mm"] < 100
    assert res["height_mm"] < 100


def test_the_walk_is_fitted_closely_at_zero_noise():
    """The walk scene (a Bandai performer, shoulder joints 0.135 of stature apart against the table's 0.22) without
    detector noise: MPJPE 32.7 mm since the shoulders' scale moves their width only; 37.3 while it scaled the
    clavicles too, and so the shoulders' height with their width."""
    from wtrack.eval.runner import CONFIGS, SCENES, evaluate, seed_of
    from wtrack.eval.scenes import NoiseModel, render

    shared = shared_path("data/mocap").parent.parent
    spec = SCENES["walk"]
    placements, camera = spec.build(shared, spec.frames)
    scene = render("walk", placements, spec.frames, camera, NoiseModel.named("none"), seed=seed_of("walk", "none", 0))
    res = evaluate(scene, CONFIGS["default"]())
    assert res["tracks"] == 1 and res["mpjpe_mm"] < 35.0, res["mpjpe_mm"]


def test_a_walker_entering_side_on_through_heavy_noise_is_not_fitted_backwards():
    """The walk scene at heavy noise (50° lens: the walker enters at the image edge, face keypoints weak): the first
    frame's facing came out backwards and the fit never recovered (MPJPE 245 mm); the new track's start turned by
    180°, solved beside it, wins where it explains the keypoints better."""
    import zlib

    from wtrack.eval.runner import CONFIGS, SCENES, evaluate
    from wtrack.eval.scenes import NoiseModel, render
    from wtrack.tracker import hypothesis_poses

    assert any(turned for _, turned in hypothesis_poses(load_skeleton()))
    shared = shared_path("data/mocap").parent.parent
    spec = SCENES["walk"]
    placements, camera = spec.build(shared, spec.frames)
    scene = render("walk", placements, spec.frames, camera, NoiseModel.named("heavy"),
                   seed=zlib.crc32(b"walk/heavy"))  # fmt: skip
    res = evaluate(scene, CONFIGS["default"]())
    assert res["tracks"] == 1 and res["mpjpe_mm"] < 100, res["mpjpe_mm"]


def test_correlated_noise_persists_over_frames_at_the_realistic_level():
    """``--noise correlated``: the realistic level's σ, with CORRELATED_SHARE of the error's variance persisting
    (lag-1 correlation near that share × ρ), where the other levels' errors are independent from frame to frame
    and drawn exactly as before (the same seed gives the same detections with the persisting share at zero)."""
    from dataclasses import replace

    from wtrack.eval.runner import SCENES
    from wtrack.eval.scenes import CORRELATED_SHARE, NoiseModel, render

    shared = shared_path("data/mocap").parent.parent
    placements, camera = SCENES["return"].build(shared, 240)
    still = placements[1:]  # the person standing: one detection a frame
    clean = render("x", still, 240, camera, NoiseModel.named("none"), seed=1)
    lag1, rms = {}, {}
    for name in ("realistic", "correlated"):
        noise = replace(NoiseModel.named(name), dropout=0.0, swap=0.0, false_positive=0.0, occlusion=0.0)
        scene = render("x", still, 240, camera, noise, seed=1)
        e = np.array([a.keypoints[0] - b.keypoints[0] for a, b in zip(scene.frames, clean.frames, strict=True)])
        lag1[name] = np.mean([np.corrcoef(e[:-1, k, c], e[1:, k, c])[0, 1] for k in range(e.shape[1])
                              for c in range(2)])  # fmt: skip
        rms[name] = np.sqrt((e**2).mean())
    assert abs(lag1["realistic"]) < 0.1 and 0.7 * CORRELATED_SHARE < lag1["correlated"] < CORRELATED_SHARE, lag1
    assert 0.8 < rms["correlated"] / rms["realistic"] < 1.25, rms
    independent = replace(NoiseModel.named("correlated"), persistent=0.0)
    a, b = (render("x", still, 60, camera, n, seed=1) for n in (independent, NoiseModel.named("realistic")))
    assert all(np.array_equal(x.keypoints, y.keypoints) for x, y in zip(a.frames, b.frames, strict=True))


def test_a_looped_clip_plays_back_and_forth_without_a_jump():
    """A short clip repeated in a scene plays forward then backward: consecutive scene frames never show clip frames
    more than one apart (a wrap-around would teleport the person: a false identity switch)."""
    from types import SimpleNamespace

    from wtrack.eval.scenes import Placement

    pl = Placement(SimpleNamespace(frames=5), start=3, clip_start=1, loop=True)
    shown = [pl.clip_frame(f) for f in range(20)]
    assert shown[:3] == [None, None, None] and shown[3:10] == [1, 2, 3, 4, 3, 2, 1]
    assert all(abs(a - b) == 1 for a, b in zip(shown[3:], shown[4:], strict=False))
    once = Placement(SimpleNamespace(frames=5), loop=False)
    assert [once.clip_frame(f) for f in range(7)] == [0, 1, 2, 3, 4, None, None]


def test_several_noise_seeds_are_averaged_per_scene_and_summarised():
    """`wtrack eval --seeds N`: one row per seed, combined per scene (means; switches summed), then over scenes."""
    import zlib

    from wtrack.eval.runner import combine_seeds, markdown, seed_of, summary

    assert seed_of("walk", "low") == zlib.crc32(b"walk/low")  # the single-seed evaluation is unchanged
    assert len({seed_of("walk", "low", k) for k in range(3)}) == 3

    def row(scene, seed, mpjpe, switches):
        return {
            "scene": scene,
            "noise": "low",
            "config": "default",
            "camera": "full",
            "seed": seed,
            "people": 2,
            "frames": 10,
            "mpjpe_mm": mpjpe,
            "pa_mpjpe_mm": mpjpe / 2,
            "root_mm": 100.0,
            "coverage": 1.0,
            "id_switches": switches,
            "height_mm": float("nan"),
            "person_frames": 20,
        }

    rows = [row("a", 0, 40.0, 0), row("a", 1, 60.0, 1), row("b", 0, 80.0, 2), row("b", 1, 100.0, 0)]
    per_scene = combine_seeds(rows)
    assert [(r["scene"], r["mpjpe_mm"], r["id_switches"], r["seeds"], r["person_frames"]) for r in per_scene] == [
        ("a", 50.0, 1, 2, 40), ("b", 90.0, 2, 2, 40)]  # fmt: skip
    (s,) = summary(rows)
    assert s["mpjpe_mm"] == 70.0 and s["pa_mpjpe_mm"] == 35.0 and s["id_switches"] == 3 and s["scenes"] == 2
    assert np.isnan(s["height_mm"])
    text = markdown(rows)
    assert "Means over 2 detector-noise seeds" in text and "| low | default | full | 2 | 70.0 | 35.0 |" in text


def test_eval_refuses_fewer_than_one_seed(capsys):
    from wtrack.cli import main

    assert main(["eval", "--seeds", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--seeds 0" in err, err
