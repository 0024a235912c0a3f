"""Offline refinement (wtrack.offline) on synthetic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from wtrack import Tracker, TrackerConfig
from wtrack.offline import (
    GLOBAL_DAMPING,
    ObservationLog,
    OfflineSettings,
    _acceleration_targets,
    _banded_system,
    _bordered_step,
    refine,
)
from wtrack.skeleton import load_skeleton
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


def test_the_global_step_system_is_the_dense_one():
    """The banded normal equations of a global step equal the dense ones built term by term: a window of 6 frames
    of 4 DOFs, acceleration terms centred from one frame before the window to one after (their outside frames
    held), random SPD blocks."""
    from scipy.linalg import solveh_banded

    rng = np.random.default_rng(1)
    W, n = 6, 4
    H = np.stack([(lambda a: a @ a.T + np.eye(n))(rng.normal(size=(n, n))) for _ in range(W)])
    g, k = rng.normal(size=(W, n)), rng.uniform(0.5, 2.0, n)
    centre = np.arange(-1, W + 1)
    acc = rng.normal(size=(len(centre), n))
    ab, rhs = _banded_system(H, g, acc, centre, k)
    A = np.zeros((W * n, W * n))
    b = -g.reshape(-1).copy()
    for t in range(W):
        A[t * n : (t + 1) * n, t * n : (t + 1) * n] += H[t]
    for r, c in enumerate(centre):
        L = np.zeros((n, W * n))  # δ ↦ the acceleration change of term r
        for o, a in ((-1, 1.0), (0, -2.0), (1, 1.0)):
            if 0 <= c + o < W:
                L[:, (c + o) * n : (c + o + 1) * n] = a * np.eye(n)
        A += L.T @ np.diag(k) @ L
        b -= L.T @ (k * acc[r])
    np.testing.assert_allclose(solveh_banded(ab, rhs.reshape(-1), lower=True), np.linalg.solve(A, b), rtol=1e-9)


def test_the_bordered_step_is_the_dense_one():
    """The global step with segment scales shared by the window's frames, solved through their Schur complement,
    equals the dense solve of the whole system: W frames of n per-frame DOFs and S scales (the last DOFs), each
    frame's linear system over all n + S, acceleration terms on the per-frame DOFs, the scales' prior counted once
    instead of W times and the table's evidence added, the scales' block damped as the frames' blocks are."""
    rng = np.random.default_rng(2)
    W, n, S = 5, 4, 2
    D = n + S
    H = np.stack([(lambda a: a @ a.T + np.eye(D))(rng.normal(size=(D, D))) for _ in range(W)])
    g = rng.normal(size=(W, D))
    free, sidx = np.arange(n), np.arange(n, D)
    k = rng.uniform(0.5, 2.0, n)
    centre = np.arange(-1, W + 1)
    acc = rng.normal(size=(len(centre), n))
    Q, table, sc = np.diag(rng.uniform(0.1, 0.3, S)), rng.uniform(1.0, 3.0, S), rng.normal(size=S) * 0.1
    ab, rhs = _banded_system(H[:, :n, :n], g[:, :n], acc, centre, k)
    step, dscale = _bordered_step(ab, rhs, np.tril(H), g, free, sidx, Q, table, sc, W)
    # The dense system over [δ_0, ..., δ_{W-1}, Δs].
    N = W * n + S
    A, b = np.zeros((N, N)), np.zeros(N)
    A[: W * n, : W * n] = _banded_to_dense(ab, W * n)
    b[: W * n] = rhs.reshape(-1)
    for t in range(W):
        A[t * n : (t + 1) * n, W * n :] = H[t][:n, n:]
        A[W * n :, t * n : (t + 1) * n] = H[t][n:, :n]
    C = H[:, n:, n:].sum(0) - (W - 1) * Q + np.diag(table)
    C[np.diag_indices(S)] = C[np.diag_indices(S)] * (1.0 + GLOBAL_DAMPING) + 1e-6
    A[W * n :, W * n :] = C
    b[W * n :] = -g[:, n:].sum(0) + (W - 1) * Q @ sc - table * sc
    want = np.linalg.solve(A, b)
    np.testing.assert_allclose(step.reshape(-1), want[: W * n], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(dscale, want[W * n :], rtol=1e-8, atol=1e-10)


def _banded_to_dense(ab: np.ndarray, N: int) -> np.ndarray:
    """The symmetric matrix [N, N] of LAPACK's lower banded form ``ab``."""
    A = np.zeros((N, N))
    for d in range(ab.shape[0]):
        i = np.arange(N - d)
        A[i + d, i] = ab[d, : N - d]
        A[i, i + d] = ab[d, : N - d]
    return A


def test_the_offline_refinement_estimates_the_segment_lengths_from_all_frames():
    """A walker whose shoulder joints are 0.65 of the table's apart and whose shanks are 12% long, tracked for two
    seconds: online the segment estimate is still on its way (shoulders -0.30, shanks +0.06 at the last frame);
    the refinement's global steps estimate one set from all frames at once and come closer for both (-0.32,
    +0.10), and the joints with them (76 → 66 mm); ``OfflineSettings.scales=False`` keeps the online estimate."""
    truth = {"scale.shoulders": -0.35, "scale.shank": 0.12}
    scene = make_scene([PersonSpec(1.70, (0.6, 9.0), (-0.6, 3.5), motion="walk", proportions=truth)], 60,
                       noise_px=2.0, seed=1)  # fmt: skip
    tr, online = _track(scene, TrackerConfig())
    names = tr.skeleton.dof_names

    def last(states):
        st = [s for f in states for s in f][-1]
        return {k: float(st.dof[names.index(k)]) for k in truth}

    joint = refine(tr, online, tr.observation_log)
    held = refine(tr, online, tr.observation_log, OfflineSettings(scales=False))
    assert last(held) == pytest.approx(last(online), abs=1e-5)  # (the log keeps the fits in float32)
    for k, v in truth.items():
        assert abs(last(joint)[k] - v) < abs(last(held)[k] - v) - 0.015, (k, last(joint), last(held))
    assert _errors(scene, joint)[0][0] < _errors(scene, held)[0][0] - 5.0


def test_the_global_steps_smooth_what_few_sweeps_leave(monkeypatch):
    """With few Gauss–Seidel sweeps (each frame solved with its neighbours held, so smoothness spreads one frame a
    sweep) the refinement has not converged; global steps, which solve every frame's linearised energy and the
    acceleration terms at once, take each person's joints closer to the truth and to less jitter (two walkers:
    4 sweeps 23.7 / 24.3 mm and 4.8 / 6.3 mm/frame², with two global steps 21.1 / 19.9 and 2.5 / 2.7; with the
    segment scales held 21.7 / 20.7, and in windows of 16 frames 21.2 / 21.0 and 2.6 / 2.8)."""
    persons = [
        PersonSpec(1.72, (-1.5, 5.0), (1.5, 5.3), motion="walk"),
        PersonSpec(1.60, (1.2, 7.0), (-1.2, 6.5), motion="walk", phase=1.5),
    ]
    scene = make_scene(persons, 45, layout="body25", noise_px=4.0, seed=5)
    tr, online = _track(scene, TrackerConfig(output_filter=False))
    few = refine(tr, online, tr.observation_log, OfflineSettings(sweeps=4, limb_flips=False, global_steps=()))
    steps = refine(tr, online, tr.observation_log, OfflineSettings(sweeps=4, limb_flips=False, global_steps=(2, 4)))
    (rel_few, acc_few), (rel_steps, acc_steps) = _errors(scene, few), _errors(scene, steps)
    for pid in rel_few:
        assert acc_steps[pid] < 0.7 * acc_few[pid], (pid, acc_few[pid], acc_steps[pid])
        assert rel_steps[pid] < rel_few[pid] - 0.5, (pid, rel_few[pid], rel_steps[pid])
    # A long track goes window by window, the frames outside held: windows of 16 frames do about as well (its
    # segment scales held, as they are in a piece longer than a window).
    import wtrack.offline as off

    held = OfflineSettings(sweeps=4, limb_flips=False, global_steps=(2, 4), scales=False)
    rel_steps = _errors(scene, refine(tr, online, tr.observation_log, held))[0]
    monkeypatch.setattr(off, "GLOBAL_WINDOW", 16)
    windowed = refine(tr, online, tr.observation_log, held)
    rel_w, acc_w = _errors(scene, windowed)
    for pid in rel_few:
        assert acc_w[pid] < 0.8 * acc_few[pid] and abs(rel_w[pid] - rel_steps[pid]) < 1.0, (pid, acc_w, rel_w)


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


def test_mirrored_limbs_negate_a_segment_along_the_viewing_ray():
    """Each limb's alternatives (joint limits lifted, so nothing is clipped): the upper segment's direction is its
    mirror in depth, the lower segment follows it rigidly or (the twist) keeps the upper in place, and no joint
    outside the limb moves; segments lying in the image plane are marked as giving no alternative."""
    import dataclasses

    from wtrack.limbs import limb_chains, mirrored_limbs

    skel = load_skeleton()
    free = dataclasses.replace(skel, dof_lower=np.full(skel.dof_count, -1e4), dof_upper=np.full(skel.dof_count, 1e4))
    chains = limb_chains(free)
    names = [(free.joint_names[j], free.joint_names[c], free.joint_names[g]) for j, c, g in chains]
    assert names == [("l_shoulder", "l_elbow", "l_wrist"), ("r_shoulder", "r_elbow", "r_wrist"),
                     ("l_hip", "l_knee", "l_ankle"), ("r_hip", "r_knee", "r_ankle")]  # fmt: skip
    rng = np.random.default_rng(0)
    n = 6
    dof = np.zeros((n, free.dof_count))
    dof[:, 2] = 4.0
    dof[:, 3:54] = rng.uniform(-0.6, 0.6, (n, 51))
    base = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    size = np.full(n, 1.7)
    alts, deep = mirrored_limbs(free, dof, size, base, chains)
    assert alts.shape == (n, 12, free.dof_count) and deep.shape == (n, 12)
    pos, _ = free.forward_kinematics(dof, size, base)

    def unit(v):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)

    def mirror(v, at):
        r = unit(at)
        return v - 2 * np.sum(v * r, -1, keepdims=True) * r

    for i, (j, c, g) in enumerate(chains):
        limb = {c, g} | {k for k in range(free.joint_count) if _descends(free, k, c)}
        others = [k for k in range(free.joint_count) if k not in limb]
        up0, lo0 = unit(pos[:, c] - pos[:, j]), unit(pos[:, g] - pos[:, c])
        for k in range(3):
            p, _ = free.forward_kinematics(alts[:, 3 * i + k], size, base)
            np.testing.assert_allclose(p[:, others], pos[:, others], atol=1e-9)
            up = unit(p[:, c] - p[:, j])
            if k != 1:  # the upper segment mirrored (the lower rigidly with it, or twisted toward its own mirror)
                np.testing.assert_allclose(up, mirror(up0, pos[:, j]), atol=1e-6)
            else:  # the twist: the elbow or knee stays, the lower segment turns toward its mirror
                np.testing.assert_allclose(p[:, c], pos[:, c], atol=1e-9)
                lo = unit(p[:, g] - p[:, c])
                want = mirror(lo0, pos[:, c])
                assert np.all(np.sum(lo * want, -1) >= np.sum(lo0 * want, -1) - 1e-9)
    # A segment in the image plane (the camera looks along z: the arm along x) is its own mirror.
    flat = np.zeros((1, free.dof_count))
    flat[0, 2] = 4.0
    _, deep = mirrored_limbs(free, flat, size[:1], base[:1], chains)
    assert not deep[0, :3].any()


def _descends(skel, k: int, a: int) -> bool:
    while k >= 0:
        if k == a:
            return True
        k = int(skel.joint_parent[k])
    return False


def test_an_arm_fitted_mirrored_in_depth_is_flipped_back_offline():
    """The online fits of a walker coming toward the camera with the left upper arm mirrored in depth (as a local
    solve that took the wrong sign keeps it): the refinement's limb alternatives find the arm again; without them
    the sweeps leave it where it was."""
    from wtrack.limbs import limb_chains, mirrored_limbs
    from wtrack.offline import OfflineSettings

    scene = make_scene([PersonSpec(1.75, (0.3, 7.5), (-0.2, 3.5), motion="walk")], 40, layout="body25",
                       noise_px=1.0, seed=3)  # fmt: skip
    tr, states = _track(scene, TrackerConfig())
    log = tr.observation_log
    skel = tr.skeleton
    chains = limb_chains(skel)
    keys = sorted(log.fit)
    g = log.geometry_at(*keys[0])
    fits = np.array([log.fit[k] for k in keys], dtype=np.float64)
    wrong, _ = mirrored_limbs(skel, fits, np.full(len(fits), g.size), np.tile(g.base, (len(fits), 1)), chains)
    bad = ObservationLog(obs=dict(log.obs), geometry=log.geometry, fit=dict(log.fit))
    for k, pose in zip(keys, wrong[:, 0], strict=True):  # limb 0 (the left arm), its upper segment mirrored
        bad.fit[k] = pose.astype(np.float32)
    arm = [skel.joint_index("l_elbow"), skel.joint_index("l_wrist")]

    def arm_error(refined):
        e = []
        for f, frame in enumerate(refined):
            for s in frame:
                if s.detection >= 0:
                    gt = scene.truth_joints[f][scene.truth_ids[f][s.detection]]
                    e.append(np.linalg.norm((s.joints_cam[arm] - s.joints_cam[0]) - (gt[arm] - gt[0]), axis=1).mean())
        return float(np.mean(e)) * 1e3

    # The sweeps alone (no global steps: on this walker those move the whole arm track across the mirror too —
    # with 16 sweeps alone the mirrored arm stays 153 mm off, clean 105; with the default global steps 98, clean 99).
    sweeps = {"global_steps": ()}
    clean = arm_error(refine(tr, states, log, OfflineSettings(limb_flips=False, **sweeps)))
    kept = arm_error(refine(tr, states, bad, OfflineSettings(limb_flips=False, **sweeps)))
    flipped = arm_error(refine(tr, states, bad, OfflineSettings(**sweeps)))
    assert kept > clean + 30.0, (clean, kept)  # the test means something: the mirrored arm is far off
    assert flipped < clean + 10.0 and flipped < kept - 30.0, (clean, kept, flipped)
    assert arm_error(refine(tr, states, bad)) < clean + 10.0  # the defaults, global steps and all


def test_the_limb_alternatives_euler_conversions_are_scipys():
    """The limbs' rotation helpers (NumPy, for per-frame use online) agree with SciPy's intrinsic Euler sequences
    and rotation vectors for every axis order."""
    from scipy.spatial.transform import Rotation

    from wtrack.limbs import _euler_angles, _euler_matrix, _rodrigues

    rng = np.random.default_rng(1)
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        angles = rng.uniform(-1.5, 1.5, (40, 3))
        m = _euler_matrix(order, angles)
        np.testing.assert_allclose(m, Rotation.from_euler(order, angles).as_matrix(), atol=1e-12)
        np.testing.assert_allclose(_euler_angles(order, m), angles, atol=1e-9)
    axis = rng.normal(size=(8, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(-3.0, 3.0, 8)
    np.testing.assert_allclose(_rodrigues(axis, angle), Rotation.from_rotvec(axis * angle[:, None]).as_matrix(),
                               atol=1e-12)  # fmt: skip


def test_offline_progress_counts_the_limb_alternatives_and_ends_at_its_total():
    """The progress callback counts the round of limb alternatives and the global steps as well as the sweeps,
    rises and ends exactly at the total that ``progress_units`` gives the progress bar; with the limbs and the
    global steps off the total is the sweeps' alone."""
    from wtrack.offline import GLOBAL_UNITS, OfflineSettings, progress_units

    scene = make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0), motion="walk")], 12, layout="body25", seed=2)
    tr, states = _track(scene, TrackerConfig())
    for settings in (OfflineSettings(sweeps=2, global_steps=()), OfflineSettings(sweeps=2, limb_flips=False,
                     global_steps=()), OfflineSettings(sweeps=2, limb_flips=False, global_steps=(1, 2))):  # fmt: skip
        calls: list[tuple[int, int]] = []
        refine(tr, states, tr.observation_log, settings, progress=lambda done, total, c=calls: c.append((done, total)))
        total = progress_units(settings, tr.skeleton)
        assert [t for _, t in calls] == [total] * len(calls)
        assert calls[-1][0] == total and all(a < b for (a, _), (b, _) in zip(calls, calls[1:], strict=False))
        assert total == 2 * 3 + len(settings.global_steps) * GLOBAL_UNITS + (27 if settings.limb_flips else 0)


def test_the_global_steps_read_either_solver_implementation_alike(monkeypatch):
    """The global steps read each frame's linear system from the solver, whose implementations lay it out
    differently (the per-thread one: H's lower triangle in [P, D, D]; the tiled one, the GPU's, run here on the CPU:
    the full matrix padded to the tile, [P, 64, 64]). Both give the same refinement (joints within 0.01 mm)."""
    import wtrack.offline as off

    persons = [
        PersonSpec(1.72, (-1.5, 5.0), (1.5, 5.3), motion="walk"),
        PersonSpec(1.60, (1.2, 7.0), (-1.2, 6.5), motion="walk", phase=1.5),
    ]
    scene = make_scene(persons, 30, layout="body25", noise_px=4.0, seed=5)
    tr, online = _track(scene, TrackerConfig(output_filter=False))
    settings = OfflineSettings(sweeps=2, limb_flips=False, global_steps=(1, 2))
    thread = refine(tr, online, tr.observation_log, settings)
    monkeypatch.setattr(off, "choose_implementation", lambda *args, **kwargs: "tiled")
    tiled = refine(tr, online, tr.observation_log, settings)
    diff = max(np.abs(a.joints_cam - b.joints_cam).max() for fa, fb in zip(thread, tiled, strict=True)
               for a, b in zip(fa, fb, strict=True))  # fmt: skip
    assert diff < 1e-5, diff
    # The steps did move the poses (the comparison means something): without them the joints differ.
    plain = refine(tr, online, tr.observation_log, OfflineSettings(sweeps=2, limb_flips=False, global_steps=()))
    assert max(np.abs(a.joints_cam - b.joints_cam).max() for fa, fb in zip(thread, plain, strict=True)
               for a, b in zip(fa, fb, strict=True)) > 1e-3  # fmt: skip
