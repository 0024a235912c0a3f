"""The online output filter (wtrack.smoothing; issue 12: jitter passes through)."""

from __future__ import annotations

import numpy as np
import pytest

import wtrack.tracker as tracker_module
from wtrack import Tracker, TrackerConfig
from wtrack.smoothing import OneEuro
from wtrack.synth import EVAL_JOINTS, PersonSpec, make_scene


def _run_filter(f: OneEuro, x: np.ndarray) -> np.ndarray:
    value, rate = x[0:1].copy(), np.zeros_like(x[0:1])
    out = [value[0].copy()]
    for t in range(1, len(x)):
        f.step(x[t : t + 1], value, rate, np.zeros(1, dtype=bool))
        out.append(value[0].copy())
    return np.array(out)


def test_one_euro_smooths_a_still_value_and_follows_a_moving_one():
    rng = np.random.default_rng(0)
    t = np.arange(150) / 30.0
    noise = rng.normal(0.0, 0.05, (150, 1))
    still = _run_filter(OneEuro(1.0, 1.0, 30.0), noise)
    assert still[30:].std() < 0.5 * noise[30:].std()
    assert np.diff(still[30:], axis=0).std() < 0.2 * np.diff(noise[30:], axis=0).std()  # frame-to-frame jitter
    ramp = 2.0 * t[:, None]  # 2 rad/s
    adaptive = _run_filter(OneEuro(1.0, 1.0, 30.0), ramp + noise)
    fixed = _run_filter(OneEuro(1.0, 0.0, 30.0), ramp + noise)
    lag_adaptive = np.abs(adaptive[60:] - ramp[60:]).mean()
    lag_fixed = np.abs(fixed[60:] - ramp[60:]).mean()
    assert lag_adaptive < 0.5 * lag_fixed  # the speed raises the cutoff: less lag
    assert lag_fixed == pytest.approx(2.0 / (2 * np.pi * 1.0), rel=0.15)  # a first-order low-pass lags v / (2π fc)


def test_one_euro_restart_takes_the_value():
    f = OneEuro(1.0, 1.0, 30.0)
    value, rate = np.zeros((2, 3)), np.ones((2, 3))
    x = np.full((2, 3), 5.0)
    f.step(x, value, rate, np.array([True, False]))
    np.testing.assert_array_equal(value[0], 5.0)
    np.testing.assert_array_equal(rate[0], 0.0)
    assert 0.0 < value[1, 0] < 5.0


def _track(scene, cfg):
    tr = Tracker(scene.camera, cfg, layout=scene.layout)
    states = []
    for det in scene.frames:
        states.append({s.id: s for s in tr.update(det) if s.detection >= 0})
    return states, tr


def _errors(scene, states):
    ji = [scene.skeleton.joint_index(n) for n in EVAL_JOINTS]
    pid = 0  # the scene's one person
    est = np.array([next(iter(s.values())).joints_cam for s in states[10:] if s])
    gt = np.array([scene.truth_joints[f][pid] for f, s in enumerate(states) if s and f >= 10])
    e = est[:, ji] - est[:, :1]
    g = gt[:, ji] - gt[:, :1]
    mpjpe = np.linalg.norm(e - g, axis=-1).mean() * 1e3
    acc = np.linalg.norm((e[2:] - 2 * e[1:-1] + e[:-2]) - (g[2:] - 2 * g[1:-1] + g[:-2]), axis=-1).mean() * 1e3
    return mpjpe, acc


def test_output_filter_removes_jitter_and_leaves_the_fit_alone():
    scene = make_scene([PersonSpec(1.75, (0.0, 5.0), (0.0, 5.0), motion="wave")], 70, noise_px=3.0, seed=11)
    raw, tr_raw = _track(scene, TrackerConfig(output_filter=False))
    filt, tr_filt = _track(scene, TrackerConfig())
    m_raw, a_raw = _errors(scene, raw)
    m_filt, a_filt = _errors(scene, filt)
    assert a_filt < 0.5 * a_raw
    assert m_filt < m_raw + 3.0
    # The filter is on the output only: the tracker's own state (what predicts the next frame) is the same fit.
    np.testing.assert_array_equal(tr_raw.slots.hist1, tr_filt.slots.hist1)
    # What is reported is one pose: joints and orientations are the forward kinematics of the reported parameters.
    s = next(iter(filt[-1].values()))
    pos, rot = tr_filt.skeleton.forward_kinematics(s.dof, s.size, s.root_base)
    np.testing.assert_allclose(s.joints_cam, pos, atol=2e-5)  # the device FK, in float32
    from scipy.spatial.transform import Rotation

    np.testing.assert_allclose(Rotation.from_quat(s.joint_quats).as_matrix(), rot, atol=2e-5)
    r = next(iter(raw[-1].values()))
    assert np.abs(s.dof - r.dof).max() > 1e-4  # and it differs from the fit


def test_clean_keypoints_are_filtered_less(monkeypatch):
    scene = make_scene([PersonSpec(1.7, (-1.5, 5.0), (1.5, 5.0), motion="walk")], 70, noise_px=0.0, seed=12)
    m_raw, _ = _errors(scene, _track(scene, TrackerConfig(output_filter=False))[0])
    m_adaptive, _ = _errors(scene, _track(scene, TrackerConfig())[0])
    monkeypatch.setattr(tracker_module, "FILTER_MAX_SCALE", 1.0)  # the cutoffs of noisy keypoints throughout
    m_fixed, _ = _errors(scene, _track(scene, TrackerConfig())[0])
    assert m_adaptive - m_raw < 0.5 * (m_fixed - m_raw)


def test_the_cli_runs_the_filter_at_the_input_frame_rate():
    """`wtrack track` gives the tracker the input's frame rate (the filter's cutoffs are in Hz) unless --set fps=."""
    from argparse import Namespace

    from wtrack.cli import _with_fps

    assert _with_fps(TrackerConfig(), Namespace(set=None), 59.94).fps == pytest.approx(59.94)
    assert _with_fps(TrackerConfig(fps=25.0), Namespace(set=["fps=25"]), 59.94).fps == 25.0
    with pytest.raises(ValueError, match="fps"):
        TrackerConfig(fps=0.0)
