"""Foundation kernels against NumPy, OpenCV and finite differences (CPU)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import warp as wp
from wtrack.kernels import (
    SolveParams,
    choose_implementation,
    energy,
    forward_kinematics,
    linearize,
    make_scratch,
    project_keypoints,
    residual_jacobian,
    solve,
)

from wtrack.synth import solve_problem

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
    pos = data.kin.joint_pos.numpy()
    rot = data.kin.joint_rot.numpy()
    inp = data.inputs
    for p in range(5):
        want_pos, want_rot = ref.fk(skel, data.dof.numpy()[p], inp.bone_offset.numpy()[p], inp.root_base.numpy()[p])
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
    jp, jr = data.kin.joint_pos.numpy().astype(np.float64), data.kin.joint_rot.numpy().astype(np.float64)
    kj = skel.site_joint[skel.layout_sites("halpe26")]
    for p in range(3):
        rmat = np.stack([ref.quat_matrix(q) for q in jr[p, kj]])
        x = jp[p, kj] + np.einsum("kab,kb->ka", rmat, data.inputs.kp_offset.numpy()[p].astype(np.float64))
        want, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, None)
        np.testing.assert_allclose(got[p], want[:, 0, :], atol=PROJ_ATOL_PX)


IMPLEMENTATIONS = ("thread", "tiled")
W_LIMIT, W_POSE, W_FLOOR, W_CONTACT, W_PRIOR = 0.3, 0.7, 400.0, 30.0, 0.01
UP = np.array([0.0, -1.0, 0.0])  # the floor's up: camera −y
FOOT_HEIGHT = 0.05  # [m] above the floor when standing


def _energy_problem(seed=1):
    """Three persons with noisy, partly missing observations, a prediction off the pose and violated limits, so
    that every term of the energy is active; the learned prior carries the stature prior's block over the segment
    scales, so its precision is block-diagonal (the kernels sum only its non-zero blocks)."""
    skel, model, data, _ = batch(3, layout="body25", seed=seed, w_pose=1.0, w_prior=W_PRIOR, stature_prior=10.0)
    rng = np.random.default_rng(seed)
    forward_kinematics(model, data)
    project_keypoints(model, data)
    kp = data.kp_px.numpy()
    conf = rng.uniform(0.3, 1.0, kp.shape[:2])
    conf[:, ::5] = 0.0  # missing keypoints
    set_observations(data, kp + rng.normal(0, 15.0, kp.shape), conf, sigma=25.0)
    dof = data.dof.numpy()
    data.inputs.dof_pred.assign((dof + rng.normal(0, 0.05, dof.shape)).astype(np.float32))
    dof[:, 20] = skel.dof_upper[20] + 0.2
    dof[:, 8] = skel.dof_lower[8] - 0.1
    data.dof.assign(dof)
    data.inputs.smooth_w.fill_(0.5)
    # A floor through each person's feet, some of them below it: every floor term is active.
    contact = model.arrays.kp_contact_row.numpy() >= 0
    inp = data.inputs
    floors = []
    for p in range(3):
        x = ref.keypoints(skel, "body25", dof[p], inp.bone_offset.numpy()[p], inp.kp_offset.numpy()[p],
                          inp.root_base.numpy()[p])[contact]  # fmt: skip
        floors.append(np.append(UP, FOOT_HEIGHT - np.median(x @ UP)))
    inp.floor.assign(np.array(floors, np.float32))
    inp.kp_floor.assign(np.tile(np.where(contact, FOOT_HEIGHT, 0.0), (3, 1)).astype(np.float32))
    return skel, model, data


class Float64Cost:
    """The cost F = Σ w(1 − exp(−r²/σ²)) + w_L·E_L + w_A·E_A + w_P·E_P + w_F·E_F + w_C·E_C of one person, in
    float64 NumPy; E_P includes the learned prior, min_k (θ − μ_k)ᵀ P_k (θ − μ_k) + c_k."""

    def __init__(self, skel, model, data, p):
        a = {k: v.numpy().astype(np.float64) for k, v in data.arrays().items()}
        m = model.arrays
        self.skel, self.p = skel, p
        self.obs, self.w, self.sigma = a["inputs.obs_px"][p], a["inputs.obs_w"][p], a["inputs.sigma"][p]
        self.pred, self.sw = a["inputs.dof_pred"][p], a["inputs.smooth_w"][p]
        self.geom = a["inputs.bone_offset"][p], a["inputs.kp_offset"][p], a["inputs.root_base"][p]
        self.lo, self.hi = m.dof_lower.numpy().astype(np.float64), m.dof_upper.numpy().astype(np.float64)
        self.smooth, self.prior = m.dof_smooth.numpy().astype(np.float64), m.dof_prior.numpy().astype(np.float64)
        self.dof = a["dof"][p]
        self.contact = np.nonzero(m.kp_contact_row.numpy() >= 0)[0]
        self.floor, self.foot_height = a["inputs.floor"][p], a["inputs.kp_floor"][p][self.contact]
        assert len(self.contact) >= 2
        D = len(self.dof)
        self.gmm_mean = m.prior_mean.numpy().astype(np.float64)
        self.gmm_prec = m.prior_prec.numpy().astype(np.float64)[:, :D, :D]
        self.gmm_const = m.prior_const.numpy().astype(np.float64)
        assert len(self.gmm_const) > 1  # the learned prior is in the problem

    def learned_prior(self, dof):
        """(cost, best component) of the learned prior."""
        d = dof - self.gmm_mean
        costs = np.einsum("ki,kij,kj->k", d, self.gmm_prec, d) + self.gmm_const
        return costs.min(), int(costs.argmin())

    def residuals(self, dof):
        return _np_keypoints_px(self.skel, "body25", dof, *self.geom) - self.obs

    def foot_heights(self, dof):
        """Each foot keypoint's height above the floor less its standing height [m]."""
        x = ref.keypoints(self.skel, "body25", dof, *self.geom)[self.contact]
        return x @ self.floor[:3] + self.floor[3] - self.foot_height

    def foot_weights(self, h):
        w = W_FLOOR * (h < 0)
        w[np.argmin(h)] += W_CONTACT
        return w

    def dof_terms(self, dof):
        v = np.maximum(dof - self.hi, 0) + np.minimum(dof - self.lo, 0)
        return W_LIMIT * v * v + self.sw * self.smooth * (dof - self.pred) ** 2 + W_POSE * self.prior * dof * dof

    def __call__(self, dof):
        r2 = np.sum(self.residuals(dof) ** 2, axis=1)
        h = self.foot_heights(dof)
        floor = np.sum(self.foot_weights(h) * h * h)
        fit = np.sum(self.w * (1 - np.exp(-r2 / self.sigma**2)))
        return fit + np.sum(self.dof_terms(dof)) + floor + self.learned_prior(dof)[0]

    def gauss_newton(self):
        """(½∇F by central differences, H = Σ ω JᵀJ + the DOF terms' ½ second derivatives) at the pose."""
        D = len(self.dof)
        half_grad, jac = np.zeros(D), np.zeros((2 * len(self.w), D))
        foot_jac = np.zeros((len(self.contact), D))
        for d in range(D):
            dp, dm = self.dof.copy(), self.dof.copy()
            dp[d] += FD_EPS
            dm[d] -= FD_EPS
            half_grad[d] = (self(dp) - self(dm)) / (4 * FD_EPS)
            jac[:, d] = ((self.residuals(dp) - self.residuals(dm)) / (2 * FD_EPS)).reshape(-1)
            foot_jac[:, d] = (self.foot_heights(dp) - self.foot_heights(dm)) / (2 * FD_EPS)
        r2 = np.sum(self.residuals(self.dof) ** 2, axis=1)
        omega = np.repeat(self.w / self.sigma**2 * np.exp(-r2 / self.sigma**2), 2)
        v = np.maximum(self.dof - self.hi, 0) + np.minimum(self.dof - self.lo, 0)
        diag = self.sw * self.smooth + W_POSE * self.prior + W_LIMIT * (v != 0)
        h = self.foot_heights(self.dof)
        assert (h < 0).any() and (h > 0).any()  # penetration and contact both active
        floor = foot_jac.T @ (self.foot_weights(h)[:, None] * foot_jac)
        gmm = self.gmm_prec[self.learned_prior(self.dof)[1]]
        return half_grad, jac.T @ (omega[:, None] * jac) + np.diag(diag) + floor + gmm


def test_energy_is_the_cost_the_solvers_minimise():
    """energy() equals Σw − F of an independent float64 implementation of every term."""
    skel, model, data = _energy_problem()
    energy(model, data, SolveParams(w_limit=W_LIMIT, w_pose=W_POSE, w_floor=W_FLOOR, w_contact=W_CONTACT))
    for p in range(3):
        cost = Float64Cost(skel, model, data, p)
        assert cost(cost.dof) > 1.0  # every term contributes
        np.testing.assert_allclose(data.energy.numpy()[p], cost.w.sum() - cost(cost.dof), rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("implementation", IMPLEMENTATIONS)
def test_solver_linearisation_matches_finite_differences(implementation):
    """The gradient and Gauss–Newton matrix that each solver implementation builds are those of the float64 cost
    (central differences): the energy the solvers actually minimise, on both paths."""
    skel, model, data = _energy_problem()
    params = SolveParams(w_limit=W_LIMIT, w_pose=W_POSE, w_floor=W_FLOOR, w_contact=W_CONTACT)
    scratch = make_scratch(model, 3, "cpu", implementation)
    linearize(model, data, params, scratch)
    D = model.dof_count
    grad, hess = scratch.arrays.grad.numpy()[:, :D], np.tril(scratch.arrays.hess.numpy()[:, :D, :D])
    for p in range(3):
        want_g, want_h = Float64Cost(skel, model, data, p).gauss_newton()
        scale = np.abs(want_g).max()
        assert scale > 1e-2  # the check is not vacuous
        np.testing.assert_allclose(grad[p], want_g, rtol=FD_RTOL, atol=FD_ATOL * scale)
        np.testing.assert_allclose(hess[p], np.tril(want_h), rtol=FD_RTOL, atol=FD_ATOL * np.abs(want_h).max())


def test_residual_jacobian_matches_finite_differences():
    """The analytic Jacobian of the projected keypoints equals central differences, DOF by DOF."""
    skel, model, data, _ = batch(2, layout="halpe26", seed=3)
    P, K, D = 2, model.keypoint_count, model.dof_count
    forward_kinematics(model, data)
    jac = wp.zeros((P, 2 * K, D), dtype=float)
    residual_jacobian(model, data, jac)
    got = jac.numpy()
    dof0 = data.dof.numpy().astype(np.float64)
    inp = data.inputs
    bones, kps, bases = inp.bone_offset.numpy(), inp.kp_offset.numpy(), inp.root_base.numpy()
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


@pytest.mark.parametrize("stage", ["fk", "project", "energy", "jacobian", "solve-thread", "solve-tiled"])
def test_inactive_slots_untouched(stage):
    """Kernels leave inactive slots' outputs exactly as they were."""
    skel, model, data, _ = batch(4)
    active = np.array([1, 0, 1, 0], dtype=np.int32)
    data.inputs.active.assign(active)
    data.kin.joint_pos.assign(np.full((4, model.joint_count, 3), 7.0, np.float32))
    data.kp_px.assign(np.full((4, model.keypoint_count, 2), 7.0, np.float32))
    data.energy.fill_(7.0)
    jac = wp.full((4, 2 * model.keypoint_count, model.dof_count), 7.0, dtype=float)
    if stage == "fk":
        forward_kinematics(model, data)
        out = data.kin.joint_pos.numpy()
    elif stage == "project":
        forward_kinematics(model, data)
        project_keypoints(model, data)
        out = data.kp_px.numpy()
    elif stage == "energy":
        energy(model, data, SolveParams())
        out = data.energy.numpy()
    elif stage == "jacobian":
        forward_kinematics(model, data)
        residual_jacobian(model, data, jac)
        out = jac.numpy()
    else:
        solve(model, data, SolveParams(iterations=3), make_scratch(model, 4, "cpu", stage.split("-")[1]))
        out = data.kp_px.numpy()
    assert np.all(out[active == 0] == 7.0)
    assert not np.all(out[active == 1] == 7.0)


def test_tiled_solver_matches_the_thread_solver():
    """The block-parallel LM (GPU path) gives the per-thread LM's solution on a real frame (CPU tiles)."""
    tr, model, data = solve_problem(16, "cpu")
    start = wp.clone(data.dof)
    solve(model, data, tr.params, make_scratch(model, 16, "cpu", "thread"))
    fused = (data.kin.joint_pos.numpy().copy(), data.energy.numpy().copy())
    wp.copy(data.dof, start)
    solve(model, data, tr.params, make_scratch(model, 16, "cpu", "tiled"))
    active = data.inputs.active.numpy() > 0
    assert active.sum() >= 8
    np.testing.assert_allclose(data.kin.joint_pos.numpy()[active], fused[0][active], atol=2e-3)
    np.testing.assert_allclose(data.energy.numpy()[active], fused[1][active], rtol=1e-3)
    assert np.abs(data.dof.numpy()[active] - start.numpy()[active]).max() > 1e-3  # it did solve


def test_solve_entry_chooses_and_checks_its_scratch():
    """The solve entry picks the per-thread path on the CPU, refuses a scratch of the wrong size, and bounds λ."""
    tr, model, data = solve_problem(4, "cpu")
    assert choose_implementation(model, "cpu", tr.params) == "thread"
    with pytest.raises(ValueError, match="scratch holds 8 slots, data 4"):
        solve(model, data, tr.params, make_scratch(model, 8, "cpu", "thread"))
    with pytest.raises(ValueError, match="implementation"):
        make_scratch(model, 4, "cpu", "fused")
    scratch = make_scratch(model, 4, "cpu", "thread")
    solve(model, data, SolveParams(iterations=30, lm_lambda=1e4, w_limit=1.0, w_pose=1.0), scratch)
    assert np.all(scratch.arrays.lam.numpy() <= 1e6)


def test_cpu_solve_split_over_threads_is_the_one_thread_solve(monkeypatch):
    """On the CPU the active persons are shared out between threads in about equal numbers, and the result is
    bit for bit the one-thread solve's (persons are independent)."""
    import importlib

    ks = importlib.import_module(solve.__module__)  # the module (the package exports its function as solve)

    tr, model, data = solve_problem(16, "cpu")
    start = wp.clone(data.dof)
    monkeypatch.setenv("WTRACK_CPU_THREADS", "1")
    assert ks._cpu_ranges(data) == [(0, 16)]
    solve(model, data, tr.params, make_scratch(model, 16, "cpu", "thread"))
    one = (data.dof.numpy().copy(), data.energy.numpy().copy())
    monkeypatch.setenv("WTRACK_CPU_THREADS", "3")
    ranges = ks._cpu_ranges(data)
    active = data.inputs.active.numpy() > 0
    counts = [int(active[a:b].sum()) for a, b in ranges]
    assert len(ranges) == min(3, int(active.sum()) // ks.CPU_MIN_PER_THREAD) and max(counts) - min(counts) <= 1
    assert ranges[0][0] == 0 and ranges[-1][1] == 16  # contiguous, covering every slot:
    assert all(b == c for (_, b), (c, _) in zip(ranges[:-1], ranges[1:], strict=True))
    wp.copy(data.dof, start)
    solve(model, data, tr.params, make_scratch(model, 16, "cpu", "thread"))
    np.testing.assert_array_equal(data.dof.numpy(), one[0])
    np.testing.assert_array_equal(data.energy.numpy(), one[1])


def test_the_solve_stops_early_only_when_converged():
    """Both LM implementations may stop once σ has annealed and an accepted step moved no DOF by more than
    ``CONVERGED_STEP``; where they do, the solution is the converged one (what 30 iterations give): the energy to
    0.2%, the joints to 2 cm (a shoulder's abduction creeps along a flat valley of the energy: its arm moves by 1.2-1.4
    cm more between 10 and 30 iterations on this frame, whose inputs come from a tracker's run). The tiled solve
    stops on the per-thread rule: the two agree to round-off, and fewer persons are left iterating at the end."""
    from wtrack.kernels import lm

    assert float(lm.CONVERGED_STEP) <= 1.0e-3
    tr, model, data = solve_problem(16, "cpu")
    # A start 0.15 rad off in every joint, so that the solve needs its iterations before any early stop.
    dof = data.dof.numpy()
    rotation = model.arrays.dof_kind.numpy()[6:] == 0
    dof[:, 6:] += np.random.default_rng(2).normal(0.0, 0.15, dof[:, 6:].shape) * rotation
    start = wp.array(dof, dtype=float, device="cpu")
    active = data.inputs.active.numpy() > 0
    out = {}
    for impl in ("thread", "tiled"):
        for n in (10, 30):
            wp.copy(data.dof, start)
            scratch = make_scratch(model, 16, "cpu", impl)
            solve(model, data, SolveParams(**{**tr.params.__dict__, "iterations": n}), scratch)
            out[impl, n] = (data.energy.numpy().copy(), data.kin.joint_pos.numpy().copy())
            if impl == "tiled" and n == 30:
                assert (scratch.arrays.accept.numpy()[active] == int(lm.CONVERGED)).any()
        np.testing.assert_allclose(out[impl, 10][0][active], out[impl, 30][0][active], rtol=2e-3)
        assert np.abs(out[impl, 10][1][active] - out[impl, 30][1][active]).max() < 0.02  # [m]
    for n, tol in ((10, 2e-3), (30, 1e-3)):  # after 10 iterations a hand differs by 1.4 mm along the valley
        np.testing.assert_allclose(out["tiled", n][0][active], out["thread", n][0][active], rtol=1e-4)
        assert np.abs(out["tiled", n][1][active] - out["thread", n][1][active]).max() < tol  # [m]


def test_the_learned_prior_is_summed_over_its_non_zero_blocks():
    """With the stature prior the learned prior covers 45 DOFs, but its precision is two blocks (the pose's 36 and
    the segment scales' 9, of which the arms' do not touch the stature): the model lists each covered DOF's
    non-zero partners, so the kernels sum 1,325 terms, not 45² = 2,025, and the lists are exactly the non-zero
    pattern (the energy and linearisation tests above check the sums against a dense float64 implementation)."""
    from wtrack import TrackerConfig, load_skeleton
    from wtrack.model import model_for_config

    skel = load_skeleton()
    model = model_for_config(skel, "body25", TrackerConfig().resolved(skel))
    m = model.arrays
    idx = m.prior_dof.numpy()
    n = len(idx)
    prec = m.prior_prec.numpy()[:, idx[:, None], idx[None, :]]
    nz = np.any(prec != 0, axis=0) | np.eye(n, dtype=bool)
    counts, lower, nbr = m.prior_nbr_n.numpy(), m.prior_nbr_lower.numpy(), m.prior_nbr.numpy()
    assert n == 45 and counts.sum() == nz.sum() <= 36**2 + 9**2  # (scales the stature ignores: fewer still)
    for i in range(n):
        assert list(nbr[i, : counts[i]]) == list(np.flatnonzero(nz[i])) and lower[i] == nz[i, : i + 1].sum()
    index = m.prior_index.numpy()
    assert np.all(index[idx] == np.arange(n)) and np.sum(index >= 0) == n


@pytest.mark.parametrize("implementation", ["thread", "tiled"])
def test_a_persons_own_iteration_cap_is_a_solve_with_that_count(implementation):
    """``PersonInputs.iterations`` caps each person's iterations (σ annealing over the person's own first half):
    a person capped at 3 gets what a 3-iteration solve gives, an uncapped one (0) the launch's 10."""
    tr, model, data = solve_problem(16, "cpu")
    dof = data.dof.numpy()
    rotation = model.arrays.dof_kind.numpy()[6:] == 0
    dof[:, 6:] += np.random.default_rng(3).normal(0.0, 0.15, dof[:, 6:].shape) * rotation
    start = wp.array(dof, dtype=float, device="cpu")
    data.inputs.sigma_start.assign(data.inputs.sigma.numpy() * 3.0)  # annealed: the schedule depends on the count
    active = data.inputs.active.numpy() > 0
    capped = active & (np.arange(16) % 2 == 0)
    out = {}
    for n, caps in ((3, None), (10, None), (10, np.where(capped, 3, 0))):
        wp.copy(data.dof, start)
        data.inputs.iterations.assign(np.zeros(16, np.int32) if caps is None else caps.astype(np.int32))
        scratch = make_scratch(model, 16, "cpu", implementation)
        solve(model, data, SolveParams(**{**tr.params.__dict__, "iterations": n}), scratch)
        out[n, caps is None] = (data.dof.numpy().copy(), data.energy.numpy().copy())
        if caps is not None:  # the last iteration each evaluated: its cap, or earlier where it converged
            ran = scratch.arrays.ran.numpy()
            assert np.all(ran[capped] == 3) and np.all(ran[active & ~capped] <= 10)
            assert ran[active & ~capped].max() > 3
    mixed, three, ten = out[10, False], out[3, True], out[10, True]
    assert np.abs(three[0][capped] - ten[0][capped]).max() > 1e-3  # the counts do differ on these persons
    for i in range(2):
        np.testing.assert_allclose(mixed[i][capped], three[i][capped], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(mixed[i][active & ~capped], ten[i][active & ~capped], rtol=1e-5, atol=1e-6)
