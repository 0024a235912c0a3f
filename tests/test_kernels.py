"""Foundation kernels against NumPy, OpenCV and finite differences (CPU)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import warp as wp
from wtrack.kernels import (
    energy,
    energy_gradient,
    energy_gradient_tape,
    forward_kinematics,
    project_keypoints,
    residual_jacobian,
)

from wtrack.slots import smooth_weights

from . import reference as ref
from .helpers import CAMERA, batch, set_observations

FK_ATOL_M = 1e-5
PROJ_ATOL_PX = 1e-3
# float32 finite differences (STYLE.md: eps 1e-4, atol 1e-3, rtol 1e-2); FD in float64 on the NumPy reference.
FD_EPS = 1e-4
FD_ATOL = 1e-3
FD_RTOL = 1e-2


def _np_keypoints_px(skel, layout, dof, bones, kps, base):
    x = ref.keypoints(skel, layout, dof, bones, kps, base)
    fx, fy, cx, cy = CAMERA.astype(np.float64)
    return np.stack([fx * x[:, 0] / x[:, 2] + cx, fy * x[:, 1] / x[:, 2] + cy], axis=1)


def test_fk_matches_numpy():
    """Warp FK equals an independent NumPy FK for random poses and sizes."""
    skel, model, data, _ = batch(5)
    forward_kinematics(model, data)
    pos = data.joint_pos.numpy()
    rot = data.joint_rot.numpy()
    for p in range(5):
        want_pos, want_rot = ref.fk(skel, data.dof.numpy()[p], data.bone_offset.numpy()[p], data.root_base.numpy()[p])
        np.testing.assert_allclose(pos[p], want_pos, atol=FK_ATOL_M)
        got_rot = np.stack([ref.quat_matrix(q) for q in rot[p]])
        np.testing.assert_allclose(got_rot, want_rot, atol=1e-5)


def test_projection_matches_opencv():
    """Projected keypoints equal cv2.projectPoints of the FK keypoints."""
    skel, model, data, _ = batch(3, layout="halpe26")
    forward_kinematics(model, data)
    project_keypoints(model, data)
    got = data.kp_px.numpy()
    K = np.array([[CAMERA[0], 0, CAMERA[2]], [0, CAMERA[1], CAMERA[3]], [0, 0, 1]], dtype=np.float64)
    jp, jr = data.joint_pos.numpy().astype(np.float64), data.joint_rot.numpy().astype(np.float64)
    kj = skel.site_joint[skel.layout_sites("halpe26")]
    for p in range(3):
        rmat = np.stack([ref.quat_matrix(q) for q in jr[p, kj]])
        x = jp[p, kj] + np.einsum("kab,kb->ka", rmat, data.kp_offset.numpy()[p].astype(np.float64))
        want, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, None)
        np.testing.assert_allclose(got[p], want[:, 0, :], atol=PROJ_ATOL_PX)


def _random_observations(data, rng, noise_px=15.0):
    kp = data.kp_px.numpy()
    obs = kp + rng.normal(0, noise_px, kp.shape)
    conf = rng.uniform(0.3, 1.0, kp.shape[:2])
    conf[:, ::5] = 0.0  # some missing keypoints
    return obs, conf


def _prepare_energy(seed=1):
    skel, model, data, _ = batch(3, layout="body25", seed=seed, requires_grad=True)
    rng = np.random.default_rng(seed)
    forward_kinematics(model, data)
    project_keypoints(model, data)
    obs, conf = _random_observations(data, rng)
    set_observations(data, obs, conf, sigma=25.0)
    dof = data.dof.numpy()
    # A prediction away from the pose and a pose outside some limits make every term active.
    data.dof_pred.assign((dof + rng.normal(0, 0.05, dof.shape)).astype(np.float32))
    dof[:, 20] = skel.dof_upper[20] + 0.2
    data.dof.assign(dof)
    data.smooth_w.fill_(0.5)
    return skel, model, data


def _fd_energy_gradient(skel, data, w_limit):
    """Central differences of the NumPy energy in float64."""
    dof0 = data.dof.numpy().astype(np.float64)
    pred = data.dof_pred.numpy().astype(np.float64)
    obs, conf = data.obs_px.numpy(), data.obs_w.numpy()
    sig = data.sigma.numpy()
    bones, kps, bases = data.bone_offset.numpy(), data.kp_offset.numpy(), data.root_base.numpy()
    sw = data.smooth_w.numpy()

    def e(p, dof):
        px = _np_keypoints_px(skel, "body25", dof, bones[p], kps[p], bases[p])
        r2 = np.sum((px - obs[p]) ** 2, axis=1)
        fit = np.sum(conf[p] * np.exp(-r2 / sig[p] ** 2))
        v = np.maximum(dof - skel.dof_upper, 0) + np.minimum(dof - skel.dof_lower, 0)
        smooth = smooth_weights(skel)
        return fit - w_limit * np.sum(v * v) - sw[p] * np.sum(smooth * (dof - pred[p]) ** 2)

    g = np.zeros_like(dof0)
    for p in range(dof0.shape[0]):
        for d in range(dof0.shape[1]):
            dp, dm = dof0[p].copy(), dof0[p].copy()
            dp[d] += FD_EPS
            dm[d] -= FD_EPS
            g[p, d] = (e(p, dp) - e(p, dm)) / (2 * FD_EPS)
    return g, np.array([e(p, dof0[p]) for p in range(dof0.shape[0])])


def test_energy_and_gradients_match_finite_differences():
    """E matches NumPy; the tape gradient and the analytic gradient both match central differences."""
    skel, model, data = _prepare_energy()
    w_limit = 0.1
    fd, e_ref = _fd_energy_gradient(skel, data, w_limit)
    energy(model, data, w_limit)
    np.testing.assert_allclose(data.energy.numpy(), e_ref, rtol=1e-4, atol=1e-4)
    g_tape = wp.zeros_like(data.dof)
    energy_gradient_tape(model, data, w_limit, g_tape)
    g_an = wp.zeros_like(data.dof)
    energy_gradient(model, data, w_limit, g_an)
    scale = np.abs(fd).max()
    np.testing.assert_allclose(g_tape.numpy(), fd, rtol=FD_RTOL, atol=FD_ATOL * scale)
    np.testing.assert_allclose(g_an.numpy(), fd, rtol=FD_RTOL, atol=FD_ATOL * scale)
    assert np.abs(fd).max() > 1e-2  # the check is not vacuous


def test_residual_jacobian_matches_finite_differences():
    """The analytic Jacobian of the projected keypoints equals central differences, DOF by DOF."""
    skel, model, data, _ = batch(2, layout="halpe26", seed=3)
    P, K, D = 2, model.keypoint_count, model.dof_count
    forward_kinematics(model, data)
    jac = wp.zeros((P, 2 * K, D), dtype=float)
    residual_jacobian(model, data, jac)
    got = jac.numpy()
    dof0 = data.dof.numpy().astype(np.float64)
    bones, kps, bases = data.bone_offset.numpy(), data.kp_offset.numpy(), data.root_base.numpy()
    for p in range(P):
        fd = np.zeros((2 * K, D))
        for d in range(D):
            dp, dm = dof0[p].copy(), dof0[p].copy()
            dp[d] += FD_EPS
            dm[d] -= FD_EPS
            up = _np_keypoints_px(skel, "halpe26", dp, bones[p], kps[p], bases[p])
            um = _np_keypoints_px(skel, "halpe26", dm, bones[p], kps[p], bases[p])
            fd[:, d] = ((up - um) / (2 * FD_EPS)).reshape(-1)
        np.testing.assert_allclose(got[p], fd, rtol=FD_RTOL, atol=FD_ATOL * np.abs(fd).max())


@pytest.mark.parametrize("stage", ["fk", "project", "energy", "jacobian"])
def test_inactive_slots_untouched(stage):
    """Kernels leave inactive slots' outputs exactly as they were."""
    skel, model, data, _ = batch(4)
    active = np.array([1, 0, 1, 0], dtype=np.int32)
    data.active.assign(active)
    sentinel_v3 = np.full((4, model.joint_count, 3), 7.0, np.float32)
    data.joint_pos.assign(sentinel_v3)
    data.kp_px.assign(np.full((4, model.keypoint_count, 2), 7.0, np.float32))
    data.energy.fill_(7.0)
    jac = wp.full((4, 2 * model.keypoint_count, model.dof_count), 7.0, dtype=float)
    if stage == "fk":
        forward_kinematics(model, data)
        out = data.joint_pos.numpy()
    elif stage == "project":
        forward_kinematics(model, data)
        project_keypoints(model, data)
        out = data.kp_px.numpy()
    elif stage == "energy":
        energy(model, data, 0.1)
        out = data.energy.numpy()
    else:
        forward_kinematics(model, data)
        residual_jacobian(model, data, jac)
        out = jac.numpy()
    assert np.all(out[active == 0] == 7.0)
    assert not np.all(out[active == 1] == 7.0)


def test_tiled_solver_matches_the_fused_solver():
    """The block-parallel LM (GPU path) gives the fused per-thread LM's solution on the same frame (CPU tiles)."""
    from wtrack.kernels import solve_lm, solve_lm_tiled

    from wtrack.bench import _solve_problem

    tr, model, data, _ = _solve_problem(16, "cpu")
    start = wp.clone(data.dof)
    solve_lm(model, data, tr.params)
    fused = (data.dof.numpy().copy(), data.joint_pos.numpy().copy(), data.energy.numpy().copy())
    wp.copy(data.dof, start)
    solve_lm_tiled(model, data, tr.params)
    active = data.active.numpy() > 0
    assert active.sum() >= 8
    np.testing.assert_allclose(data.joint_pos.numpy()[active], fused[1][active], atol=2e-3)
    np.testing.assert_allclose(data.energy.numpy()[active], fused[2][active], rtol=1e-3)
    assert np.abs(data.dof.numpy()[active] - start.numpy()[active]).max() > 1e-3  # it did solve
