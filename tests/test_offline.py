"""Offline refinement (wtrack.offline) on synthetic scenes."""

from __future__ import annotations

import numpy as np

from wtrack import Tracker, TrackerConfig
from wtrack.offline import ObservationLog, _acceleration_targets, refine
from wtrack.synth import EVAL_JOINTS, PersonSpec, make_scene


def _track(scene, cfg):
    tr = Tracker(scene.camera, cfg, layout=scene.layout)
    tr.observation_log = ObservationLog()
    return tr, [tr.update(det) for det in scene.frames]


def _errors(scene, states):
    """Root-relative MPJPE [mm] and acceleration error [mm/frame²] per truth person."""
    ji = [scene.skeleton.joint_index(n) for n in EVAL_JOINTS]
    rel, est_seq, gt_seq = {}, {}, {}
    for f, frame in enumerate(states):
        for s in frame:
            if s.detection < 0:
                continue
            pid = scene.truth_ids[f][s.detection]
            gt, est = scene.truth_joints[f][pid], s.joints_cam
            e, g = est[ji] - est[0], gt[ji] - gt[0]
            rel.setdefault(pid, []).append(np.linalg.norm(e - g, axis=1).mean() * 1e3)
            est_seq.setdefault(pid, []).append(e)
            gt_seq.setdefault(pid, []).append(g)
    accel = {}
    for pid in est_seq:
        e, g = np.array(est_seq[pid]), np.array(gt_seq[pid])
        a = (e[2:] - 2 * e[1:-1] + e[:-2]) - (g[2:] - 2 * g[1:-1] + g[:-2])
        accel[pid] = np.linalg.norm(a, axis=-1).mean() * 1e3
    return {p: float(np.mean(v)) for p, v in rel.items()}, accel


def test_acceleration_targets_are_the_exact_minimiser():
    """c_t‖θ_t − m_t‖² + const equals the acceleration terms that hold θ_t, for every t (ends included)."""
    rng = np.random.default_rng(0)
    theta = rng.normal(size=(7, 3))

    def total(th):
        return sum(np.sum((th[w - 1] - 2 * th[w] + th[w + 1]) ** 2) for w in range(1, len(th) - 1))

    t = np.arange(7)
    c, m = _acceleration_targets(theta, t)
    for i in t:
        for _ in range(3):
            x = rng.normal(size=3)
            a, b = theta.copy(), theta.copy()
            a[i], b[i] = x, m[i]
            np.testing.assert_allclose(total(a) - total(b), c[i] * np.sum((x - m[i]) ** 2), atol=1e-9)


def test_offline_refinement_beats_online_on_the_same_input():
    """Two walkers and a crouching person with detector noise: refined over the whole sequence, every person's
    joints are closer to the truth and far less jittery than the online fit of the same detections."""
    persons = [
        PersonSpec(1.72, (-1.5, 5.0), (1.5, 5.3), motion="walk"),
        PersonSpec(1.60, (1.2, 7.0), (-1.2, 6.5), motion="walk", phase=1.5),
        PersonSpec(1.80, (0.2, 4.2), (0.2, 4.2), motion="crouch", facing=-2.0),
    ]
    scene = make_scene(persons, 45, layout="body25", noise_px=4.0, seed=5)
    tr, online = _track(scene, TrackerConfig(output_filter=False))  # the per-frame fit as it is
    refined = refine(tr, online, tr.observation_log)
    # The refinement starts from the fits the log kept, not from the reported poses: with the online output filter
    # on (smoothed, so lagging poses reported) it gives the same result.
    tr_f, online_f = _track(scene, TrackerConfig())
    refined_f = refine(tr_f, online_f, tr_f.observation_log)
    for a, b in zip(refined, refined_f, strict=True):
        for sa, sb in zip(a, b, strict=True):
            np.testing.assert_allclose(sa.joints_cam, sb.joints_cam, atol=1e-6)
    rel_on, acc_on = _errors(scene, online)
    rel_off, acc_off = _errors(scene, refined)
    assert set(rel_on) == set(rel_off) == {0, 1, 2}
    for pid in rel_on:
        assert rel_off[pid] < rel_on[pid], (pid, rel_on[pid], rel_off[pid])
        assert acc_off[pid] < 0.6 * acc_on[pid], (pid, acc_on[pid], acc_off[pid])
    # Same frames, same tracks, same statuses: only the motion changes.
    assert [[(s.id, s.status) for s in f] for f in refined] == [[(s.id, s.status) for s in f] for f in online]
    # One set of bone lengths per person over the whole track.
    for tid in {s.id for f in refined for s in f}:
        bones = [np.linalg.norm(s.joints_cam[1:] - s.joints_cam[tr.skeleton.joint_parent[1:]], axis=1)
                 for f in refined for s in f if s.id == tid]  # fmt: skip
        assert np.ptp(np.array(bones), axis=0).max() < 1e-4


def test_refinement_in_small_chunks_is_the_same_and_a_late_log_lines_up():
    """Solving a few person-frames per launch (bounded memory) gives the same refinement as one launch, and states
    collected only from some frame on (log attached late) are matched to their own observations."""
    from wtrack.offline import OfflineSettings

    scene = make_scene([PersonSpec(1.7, (-1.5, 5.0), (1.5, 5.3), motion="walk"),
                        PersonSpec(1.8, (1.0, 6.0), (-1.0, 6.0), motion="walk", phase=1.0)], 24, layout="body25",
                       noise_px=2.0, seed=9)  # fmt: skip
    tr, states = _track(scene, TrackerConfig())
    whole = refine(tr, states, tr.observation_log, OfflineSettings(sweeps=2))
    small = refine(tr, states, tr.observation_log, OfflineSettings(sweeps=2, chunk=7))
    for a, b in zip(whole, small, strict=True):
        for sa, sb in zip(a, b, strict=True):
            np.testing.assert_allclose(sa.joints_cam, sb.joints_cam, atol=1e-5)
    # A log attached after frame 8: refine the states from there on.
    late = Tracker(scene.camera, TrackerConfig(), layout=scene.layout)
    for det in scene.frames[:8]:
        late.update(det)
    late.observation_log = ObservationLog()
    tail = [late.update(det) for det in scene.frames[8:]]
    refined = refine(late, tail, late.observation_log, OfflineSettings(sweeps=2))
    for f, frame in enumerate(refined):
        for s in frame:
            if s.detection >= 0:
                assert np.nanmedian(s.residuals) < 10.0, (f, np.nanmedian(s.residuals))  # fitted to its own frame


def test_a_re_identified_track_is_refined_piece_by_piece():
    """A walker hidden for 1.5 s and re-identified under the same id: refinement treats the frames before and after
    the gap as two pieces (no motion term across the gap, each with the geometry it had), so it improves both — the
    acceleration term across 45 missing frames would pull the poses at the gap's ends toward each other."""
    from wtrack import Detections

    scene = make_scene([PersonSpec(1.75, (-1.5, 5.0), (1.5, 5.0), motion="walk")], 100, layout="body25",
                       noise_px=3.0, seed=4)  # fmt: skip
    hidden = range(30, 75)
    frames = [Detections(d.keypoints[:0], d.confidence[:0], d.layout, index=f) if f in hidden else d
              for f, d in enumerate(scene.frames)]  # fmt: skip
    tr = Tracker(scene.camera, TrackerConfig(), layout=scene.layout)
    tr.observation_log = ObservationLog()
    online = [tr.update(det) for det in frames]
    assert {s.id for f in online for s in f} == {0}  # one id before and after
    refined = refine(tr, online, tr.observation_log)
    rel_on, acc_on = _errors(scene, online)
    rel_off, acc_off = _errors(scene, refined)
    assert rel_off[0] < rel_on[0] and acc_off[0] < 0.6 * acc_on[0], (rel_on, rel_off, acc_on, acc_off)
    # Each piece is refined against its own frames: the frame before the gap stays close to its online fit.
    before = [f for f in range(len(online)) if online[f] and f < 30][-1]
    step = np.linalg.norm(refined[before][0].joints_cam[0] - online[before][0].joints_cam[0])
    assert step < 0.1, step
