"""Offline refinement: every track re-solved over the whole sequence, with its future frames.

Online, frame t is fitted knowing only frames ≤ t. A recorded video allows better: each track is refined as one
problem over all its frames,

    min_θ Σ_t F_t(θ_t) + λ Σ_t ‖θ_{t−1} − 2θ_t + θ_{t+1}‖²_S

(F_t the per-frame energy of :mod:`wtrack.kernels.energy` — fit, limits, pose prior, floor — and S the smoothness
term's per-DOF weights), with one set of segment lengths per person — started from the tracker's last estimate and
estimated by the global steps (below) from all the person's frames at once — and the frames in which it was lost
(unmatched between two matches) filled in by the motion term alone. The acceleration
penalty, unlike the online constant-velocity term, costs nothing for steady motion and uses the frames after t.

It is solved by block Gauss–Seidel over frames: frames three apart do not share a term, so each sweep solves all
t ≡ c (mod 3) of every track at once — one batched launch over persons × frames, the frames' neighbours held —
for c = 0, 1, 2. Each solve is the online solver itself with the motion target θ̂_t and weight set to the exact
minimiser of the acceleration terms that involve θ_t (``smooth_w`` = λ·c_t, ``dof_pred`` = m_t). Sweeps spread
smoothness one frame at a time, so between them each track piece takes *global steps*: one Gauss–Newton step of the
whole objective over all its frames at once (the solver's linearisation of every frame, the acceleration terms
exact; a banded linear system, bordered by the piece's segment scales), kept where the objective falls.

Before the sweeps, every observed frame is also solved from its arms and legs mirrored in depth
(:mod:`wtrack.limbs`): both signs of a limb project alike and a local solve never crosses from one to the other, so
a limb the online fit took with the wrong sign stays wrong through any amount of smoothing. Per track, a Viterbi
choice over its frames (one alternative or none per frame, a cost per change) takes the mirror where the frames
agree it explains them better.

Use: give the tracker an :class:`ObservationLog` before tracking (``tracker.observation_log = ObservationLog()``,
or ``wtrack track --offline``), then :func:`refine` the states it produced.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.linalg import LinAlgError, solveh_banded

from .kernels import DofKind, forward_kinematics, linearize, make_data, make_scratch, project_keypoints, solve
from .kernels.solve import choose_implementation
from .limbs import limb_chains, mirrored_limbs
from .types import PersonState, TrackStatus


@dataclass
class _TrackGeometry:
    size: float
    bone: np.ndarray
    kpoff: np.ndarray
    base: np.ndarray
    kp_floor: np.ndarray


@dataclass
class ObservationLog:
    """What the tracker fitted each frame, kept for :func:`refine`: per (track id, frame index) the observed
    keypoints [px] (undistorted) [K, 2], their confidences [K] and σ [px]; per track its geometry (size, offsets,
    rest-pose base) as (first frame, geometry) versions, a new one whenever it changes (a size refined, a track
    re-identified from another slot); per (track id, frame index) the fitted pose [D] where given — the refinement
    starts from it rather than from the reported pose, which the online output filter has smoothed (and so
    lagged)."""

    obs: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, float]] = field(default_factory=dict)
    geometry: dict[int, list[tuple[int, _TrackGeometry]]] = field(default_factory=dict)
    fit: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)  # float32: 4·D bytes a person-frame

    def add(self, frame: int, track_id: int, obs: np.ndarray, w: np.ndarray, sigma: float, geometry,
            fit: np.ndarray | None = None) -> None:  # fmt: skip
        self.obs[(int(track_id), int(frame))] = (obs.astype(np.float32), w.astype(np.float32), float(sigma))
        if fit is not None:
            self.fit[(int(track_id), int(frame))] = np.array(fit, dtype=np.float32)  # as the solve's precision
        g = _TrackGeometry(*geometry)
        versions = self.geometry.setdefault(int(track_id), [])
        last = versions[-1][1] if versions else None
        if last is None or last.size != g.size or not (np.array_equal(last.base, g.base)
                                                        and np.array_equal(last.bone, g.bone)):  # fmt: skip
            versions.append((int(frame), g))

    def geometry_at(self, track_id: int, frame: int) -> _TrackGeometry:
        """The track's geometry in force at ``frame`` (the tracker's frame count)."""
        versions = self.geometry[int(track_id)]
        g = versions[0][1]
        for start, v in versions:
            if start > frame:
                break
            g = v
        return g


@dataclass
class OfflineSettings:
    """Settings of :func:`refine`."""

    weight: float = 150.0
    """λ: weight of the acceleration term (per DOF times the smoothness weights s_d) [1/rad²·frame⁴]. Chosen on
    six wtrack eval scenes at realistic noise: 2 / 10 / 40 / 100 give MPJPE 74.6 / 74.1 / 72.7 / 73.2 mm and
    acceleration error 25 / 15 / 9.7 / 8.2 mm/frame² (40 and 100 with 8 sweeps); re-measured on the 15 scenes
    (seventh session): 40 / 150 / 400 / 1000 give MPJPE 68.2 / 68.3 / 68.2 / 68.4 mm and acceleration error
    9.2 / 7.7 / 7.5 / 7.5 mm/frame² (what is left is not the joints' jitter: depth flips and the scales). With
    the global steps (twelfth session, one draw, realistic noise) 75 / 150 / 300 give MPJPE 57.1 / 57.6 / 58.3 mm and
    acceleration error 6.7 / 6.0 / 5.7 mm/frame²: the trade is even, so 150 stays."""
    weight_translation: float = 2.0
    """λ of the root's translation (times its smoothness weight, 1/(0.1 m)²): lower than the joints' because the
    fit pins the root only weakly (a shift moves every keypoint alike, against σ-wide robust fit terms), so a large
    weight would let the motion term override where the person is."""
    sweeps: int = 8
    """Gauss–Seidel sweeps (each solves every frame once, its neighbours held). Alone they converge slowly — a
    frame's neighbours move after it, so smoothness spreads a frame a sweep: on wtrack eval (15 scenes, realistic
    noise, one draw, no global steps) 16 / 32 / 64 sweeps gave MPJPE 60.1 / 59.6 / 59.3 mm and acceleration error
    7.1 / 6.5 / 6.2 mm/frame²; with the global steps (``global_steps``) 8 are enough (57.6 mm, 6.0)."""
    iterations: int = 6
    """Solver iterations per frame and sweep (warm-started from the previous sweep)."""
    chunk: int = 8192
    """Person-frames solved per launch (bounds the refinement's memory on long recordings)."""
    sigma_anneal: float = 4.0
    """Each solve starts with the fit term's σ this many times wider (narrowing to σ, as for a new track): the
    Welsch fit term is blind to keypoints many σ away, such as those of a track that lagged behind its person."""
    limb_flips: bool = True
    """Before the sweeps, every observed frame is solved again from its limbs mirrored in depth
    (:mod:`wtrack.limbs`: each arm and leg's upper segment, lower segment, both) and takes the best that explains
    the frame clearly better (``flip_margin``): a local solve never crosses from one depth sign to the other."""
    flip_margin: float = 0.005
    """A mirrored limb replaces the frame's pose when its energy (fit, priors, no motion term) is larger by this
    fraction of Σw than the pose's own, solved alike."""
    flip_rounds: int = 1
    """How often the limbs are tried: before the first sweep and then evenly between sweeps (a second round starts
    from poses the motion term has made consistent, and finds a second limb flipped in the same frames)."""
    global_steps: tuple[int, ...] = (2, 4, 6, 8)
    """The sweeps before which each track takes a global step (``sweeps`` itself: after the last): one
    Gauss–Newton step of the whole objective over all its frames at once — every frame's linearised energy and
    the acceleration terms, a banded linear system — kept where the objective falls (halved up to twice). A global
    step moves whole stretches of a track together, the root included, where the sweeps move a frame against its
    held neighbours. wtrack eval, 15 scenes, realistic noise, one draw: 16 sweeps alone / with steps before sweeps
    8 and 12 / before 4, 8, 12 and after 16 / 8 sweeps with steps before 2, 4, 6 and after 8 (the default): MPJPE
    60.1 / 57.9 / 57.6 / 57.6 mm, root error 109 / 95 / 92 / 92 mm, acceleration error 7.1 / 6.0 / 6.0 / 6.0
    mm/frame²; CPU time per frame for 8 persons 45-49 / 47-53 / 51-53 / 34-36 ms."""
    scales: bool = True
    """The global steps also estimate each track piece's one set of segment scales from all its frames at once (a
    bundle adjustment; pieces up to ``GLOBAL_WINDOW`` frames), where the tracker estimates them over the frames
    (``TrackerConfig.segment_memory``); False keeps the tracker's last estimate."""
    flip_switch: float = 0.02
    """What a change of choice from one frame to the next costs (fraction of Σw): the choice is made per track
    over all its frames at once, so a run of frames that each prefer the mirror a little outweighs one that
    prefers it a lot."""


GLOBAL_WINDOW = 512
"""Frames of a track solved together by a global step (longer pieces go window by window, the rest held)."""
GLOBAL_BATCH = 2048
"""Frames whose linear systems a global step computes in one batched run (their Gauss–Newton matrices, 16 KB a
frame, bound its memory)."""
GLOBAL_DAMPING = 0.1
"""Relative diagonal damping of the global step's system (Levenberg–Marquardt): on wtrack eval (15 scenes, realistic
noise, one draw) 0.01 / 0.1 / 1 gave MPJPE 57.7 / 57.9 / 58.6 mm, root error 92 / 95 / 103 mm (0.001, on two scenes
only: the walk 39.2 against 37.9 mm); 0.1 is the safer of the two best."""
GLOBAL_UNITS = 3
"""A global step counts as this many of the progress bar's units (a colour of a sweep is one)."""

FLIP_UNITS = 27
"""A round of limb alternatives counts as this many of the progress bar's units (a colour of a sweep is one): it
solves every observed frame from up to 13 starts, which took as long as nine sweeps (8 persons, CPU)."""


def progress_units(settings: OfflineSettings, skeleton) -> int:
    """The units :func:`refine` reports progress in for ``settings`` and ``skeleton`` (its ``progress`` total)."""
    rounds = max(1, settings.flip_rounds) if settings.limb_flips and limb_chains(skeleton) else 0
    steps = sum(1 for k in set(settings.global_steps) if 0 <= k <= settings.sweeps)
    return settings.sweeps * 3 + rounds * FLIP_UNITS + steps * GLOBAL_UNITS


def _banded_system(H: np.ndarray, g: np.ndarray, acc: np.ndarray, centre: np.ndarray,
                   k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The normal equations of one global step over W frames of n DOFs, in LAPACK's lower banded form.

    Minimises Σ_t (2g_tᵀδ_t + δ_tᵀH_tδ_t) + Σ_r Σ_d k_d (a_rd + δ_{c_r−1,d} − 2δ_{c_r,d} + δ_{c_r+1,d})² over δ
    [W, n], frame-major: H [W, n, n] (its lower triangle read), g [W, n]; the acceleration terms r at window
    frames ``centre`` [R] (a frame index outside [0, W) is held: its δ is 0) with current accelerations ``acc``
    [R, n] and weights k [n].
    Returns (ab [2n + 1, W·n], rhs [W, n]) for ``scipy.linalg.solveh_banded(ab, rhs.ravel(), lower=True)``: a
    frame's block is dense, frames one and two apart couple each DOF with itself only, so the band is 2n wide."""
    W, n = g.shape
    coef = {-1: 1.0, 0: -2.0, 1: 1.0}
    ab = np.zeros((2 * n + 1, W * n))
    i, j = np.tril_indices(n)
    ab[(i - j)[None, :], np.arange(W)[:, None] * n + j[None, :]] += H[:, i, j]
    rhs = -g.copy()
    d = np.arange(n)
    for o1 in (-1, 0, 1):
        f1 = centre + o1
        ok1 = (f1 >= 0) & (f1 < W)
        rhs[f1[ok1]] -= coef[o1] * k * acc[ok1]
        for o2 in (-1, 0, 1):
            if o2 > o1:
                continue
            f2 = centre + o2
            ok = ok1 & (f2 >= 0) & (f2 < W)
            ab[(o1 - o2) * n, f2[ok][:, None] * n + d[None, :]] += coef[o1] * coef[o2] * k
    return ab, rhs


def _bordered_step(ab: np.ndarray, rhs: np.ndarray, H: np.ndarray, g: np.ndarray, free: np.ndarray,
                   sidx: np.ndarray, Q: np.ndarray, table: np.ndarray, sc: np.ndarray,
                   W: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The global step with the piece's segment scales shared by its W frames: the banded system of the per-frame
    DOFs (``ab``, ``rhs`` [W, n] of :func:`_banded_system`) bordered by the S scales, solved by their Schur
    complement. H [W, D, D] (lower triangle; the scales are the last DOFs, so each frame's scale rows hold its
    scale × pose block), g [W, D] the frames' linear systems; the prior Q [S, S] counts once instead of W times
    and the table ``table`` [S] (its precision as evidence) once, at the scales ``sc`` [S].
    Returns (the per-frame step [W, n], the scales' step [S])."""
    n, S = len(free), len(sidx)
    B = H[:, sidx][:, :, free].astype(np.float64)  # [W, S, n]: scale rows, pose columns (below the diagonal)
    B = B.transpose(0, 2, 1).reshape(W * n, S)
    Hss = H[:, sidx][:, :, sidx].astype(np.float64).sum(0)
    Hss = np.tril(Hss) + np.tril(Hss, -1).T
    C = Hss - (W - 1) * Q + np.diag(table)
    C[np.diag_indices(S)] = C[np.diag_indices(S)] * (1.0 + GLOBAL_DAMPING) + 1e-6
    rhs_s = -g[:, sidx].astype(np.float64).sum(0) + (W - 1) * Q @ sc - table * sc
    X = solveh_banded(ab, np.column_stack([rhs.reshape(-1), B]), lower=True)
    Xp, XB = X[:, 0], X[:, 1:]
    schur = C - B.T @ XB
    dscale = np.linalg.solve(schur, rhs_s - B.T @ Xp)
    return (Xp - XB @ dscale).reshape(W, n), dscale


def _acceleration_targets(theta: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For frames ``t`` of one track's poses ``theta`` [T, D]: (c_t [n], m_t [n, D]) such that the acceleration
    terms Σ_w ‖θ_{w−1} − 2θ_w + θ_{w+1}‖² that involve θ_t are c_t‖θ_t − m_t‖² + const."""
    T = len(theta)
    c = np.zeros(len(t))
    acc = np.zeros((len(t), theta.shape[1]))
    for centre_off, a in ((-1, 1.0), (0, -2.0), (1, 1.0)):
        w = t - centre_off  # the window centred at w holds θ_t with coefficient a
        ok = (w >= 1) & (w <= T - 2)
        wi = np.clip(w, 1, T - 2)
        r = theta[wi - 1] - 2.0 * theta[wi] + theta[wi + 1] - a * theta[t]  # the window's residual without θ_t
        c += np.where(ok, a * a, 0.0)
        acc += np.where(ok[:, None], -a * r, 0.0)
    m = np.where(c[:, None] > 0, acc / np.maximum(c, 1e-12)[:, None], theta[t])
    return c, m


def _piecewise_choice(gain: np.ndarray, switch: float) -> np.ndarray:
    """The variant per frame [T] maximising Σ_t gain[t, v_t] − switch · #(v_t ≠ v_{t−1}) (Viterbi; ``gain`` [T, V]):
    a limb's depth sign changes only where the frames after the change agree on it, not on one frame's noise."""
    T, V = gain.shape
    if T == 0:
        return np.zeros(0, dtype=np.int64)
    score = gain[0].copy()
    back = np.zeros((T, V), dtype=np.int64)
    for t in range(1, T):
        stay = score
        move = score.max() - switch
        back[t] = np.where(stay >= move, np.arange(V), score.argmax())
        score = np.maximum(stay, move) + gain[t]
    out = np.empty(T, dtype=np.int64)
    out[-1] = score.argmax()
    for t in range(T - 1, 0, -1):
        out[t - 1] = back[t, out[t]]
    return out


def refine(tracker, states: list[list[PersonState]], log: ObservationLog,
           settings: OfflineSettings | None = None, progress=None) -> list[list[PersonState]]:  # fmt: skip
    """Refine the per-frame ``states`` a tracker produced (with ``log`` attached) over the whole sequence.

    ``states``: the results of the tracker's latest ``len(states)`` ``update()`` calls, in order.

    Returns states of the same frames and tracks: poses, joints and reprojections refined; tracks' lost frames
    between two matched frames refined by motion alone (still marked lost); everything else unchanged.
    ``progress(done, total)`` is called after each sweep and each round of limb alternatives.
    """
    s = settings or OfflineSettings()
    skel, model, cam = tracker.skeleton, tracker.model, tracker.camera
    scale = skel.dof_kind == DofKind.SCALE
    translation = skel.dof_kind == DofKind.TRANSLATION
    # Each track's frames from its first to its last matched one (lost frames in between included).
    tracks: dict[int, list[tuple[int, int]]] = {}
    for fi, frame_states in enumerate(states):
        for k, st in enumerate(frame_states):
            tracks.setdefault(st.id, []).append((fi, k))
    # states[i] is the tracker's frame (tracker.frame − len(states) + i): the log is keyed by the tracker's count.
    offset = int(tracker.frame) - len(states)
    # A track whose reported frames break (dormant, then re-identified) is refined piece by piece, each piece with
    # the geometry it had: the motion term must not bridge the gap, and a track re-identified from another slot
    # comes back with that slot's size and rest pose.
    rows = []  # (track id, [(index into states, position in states[index])], geometry)
    for tid, whole in tracks.items():
        if tid not in log.geometry:
            continue
        cuts = [0] + [i for i in range(1, len(whole)) if whole[i][0] != whole[i - 1][0] + 1] + [len(whole)]
        for a, b in zip(cuts[:-1], cuts[1:], strict=True):
            seq = whole[a:b]
            seen = [i for i, (fi, k) in enumerate(seq) if (tid, fi + offset) in log.obs]
            if len(seen) < 3:
                continue
            seq = seq[seen[0] : seen[-1] + 1]
            rows.append((tid, seq, log.geometry_at(tid, seq[-1][0] + offset)))
    if not rows:
        return states
    # One flat batch: slot = (track, frame). theta holds every slot's pose, updated colour by colour.
    slot_track = np.concatenate([np.full(len(seq), i) for i, (_, seq, _) in enumerate(rows)])
    slot_t = np.concatenate([np.arange(len(seq)) for _, seq, _ in rows])
    first = np.cumsum([0] + [len(seq) for _, seq, _ in rows])[:-1]
    N, D, K = len(slot_track), skel.dof_count, tracker.K
    theta = np.zeros((N, D))
    obs, w, sigma = np.zeros((N, K, 2)), np.zeros((N, K)), np.full(N, 10.0)
    bone = np.zeros((N, skel.joint_count, 3))
    kpoff, kp_floor, base = np.zeros((N, K, 3)), np.zeros((N, K)), np.zeros((N, 4))
    for i, (tid, seq, g) in enumerate(rows):
        sl = slice(first[i], first[i] + len(seq))
        theta[sl] = [log.fit.get((tid, fi + offset), states[fi][k].dof) for fi, k in seq]
        for j, (fi, _) in enumerate(seq):
            o = log.obs.get((tid, fi + offset))
            if o is not None:
                obs[first[i] + j], w[first[i] + j], sigma[first[i] + j] = o
        observed = w[sl].sum(1) > 0
        # One set of segment lengths per person, to start from (the global steps estimate it from all the frames):
        # where the tracker estimates them over the frames as evidence grows (TrackerConfig.segment_memory), its last
        # one, which rests on the most frames (wtrack eval, three noise
        # seeds: MPJPE 58.6 / 66.0 → 58.3 / 65.9 mm at low / realistic noise against the median, heights 42 → 38 /
        # 41 mm); else the median of its online estimates over its matched frames.
        if tracker._segment_info is not None:
            theta[sl, scale] = theta[sl][observed][-1, scale]
        else:
            theta[sl, scale] = np.median(theta[sl][observed][:, scale], axis=0)
        bone[sl], kpoff[sl], kp_floor[sl], base[sl] = g.bone, g.kpoff, g.kp_floor, g.base
    # The solves run over at most ``chunk`` slots at a time: memory stays bounded however long the recording.
    C = int(min(N, max(1, s.chunk)))
    data = make_data(model, C, tracker.device)
    inp = data.inputs
    inp.camera.assign(np.tile(cam.intrinsics.astype(np.float32), (C, 1)))
    inp.floor.assign(np.tile(tracker._floor_plane(), (C, 1)).astype(np.float32))
    if tracker._segment_info is not None:  # the scales' smoothness is per frame of evidence: hold them firmly
        from .tracker import HELD_FRAMES

        inp.scale_w.fill_(HELD_FRAMES)
    params = replace(tracker.params, iterations=s.iterations)
    scratch = make_scratch(model, C, tracker.device, choose_implementation(model, tracker.device, params))
    per_slot = ((inp.bone_offset, bone), (inp.kp_offset, kpoff), (inp.root_base, base), (inp.kp_floor, kp_floor),
                (inp.obs_px, obs), (inp.obs_w, w), (inp.sigma, sigma),
                (inp.sigma_start, sigma * s.sigma_anneal))  # fmt: skip

    def run(idx: np.ndarray, smooth: np.ndarray | None, target: np.ndarray | None,
            start: np.ndarray | None = None, lin: tuple | None = None) -> np.ndarray | None:  # fmt: skip
        """Solve (or, without a target, only evaluate FK and projection of) slots ``idx`` in chunks, into theta.
        With ``start`` (poses [len(idx), D], a slot may be listed more than once), solve from it without a motion
        term and return each row's energy instead, theta untouched and the solutions in ``start``. With ``lin``
        = (poses [n, D], g out [n, D], H out [n, D, D]): each row's energy E at the pose (no motion term) is
        returned, and where g is given the frame's linear system (g = ½∇F, H its Gauss–Newton matrix: only its lower
        triangle is read, the per-thread solver fills no more) written."""
        energy = np.zeros(len(idx)) if (start is not None or lin is not None) else None
        for a in range(0, len(idx), C):
            part = idx[a : a + C]
            n = len(part)
            pad = np.zeros(C - n, dtype=np.int64) + part[0]  # filler rows, inactive
            rows_ = np.concatenate([part, pad])
            for arr, host in per_slot:
                arr.assign(np.asarray(host[rows_], dtype=np.float32))
            active = np.zeros(C, dtype=np.int32)
            active[:n] = 1
            inp.active.assign(active)
            if lin is not None:
                at, g_out, h_out = lin
                data.dof.assign(np.concatenate([at[a : a + n], theta[pad]]).astype(np.float32))
                inp.smooth_w.zero_()
                if g_out is not None:
                    linearize(model, data, params, scratch)
                    # Only the n rows in use come back (a GPU's scratch holds C of them, 16 KB each).
                    g_out[a : a + n] = scratch.arrays.grad[:n].numpy()[:, :D]
                    h_out[a : a + n] = scratch.arrays.hess[:n].numpy()[:, :D, :D]
                solve(model, data, replace(params, iterations=0), scratch)
                energy[a : a + n] = data.energy.numpy()[:n]
                continue
            if start is not None:
                first_pose = np.concatenate([start[a : a + n], theta[pad]]).astype(np.float32)
                data.dof.assign(first_pose)
                inp.smooth_w.zero_()
                inp.dof_pred.assign(first_pose)
                solve(model, data, params, scratch)
                start[a : a + n] = data.dof.numpy()[:n]
                energy[a : a + n] = data.energy.numpy()[:n]
                continue
            data.dof.assign(theta[rows_].astype(np.float32))
            if target is None:
                forward_kinematics(model, data)
                project_keypoints(model, data)
                joints[part] = data.kin.joint_pos.numpy()[:n]
                kp[part] = data.kp_px.numpy()[:n]
                continue
            inp.smooth_w.assign(smooth[rows_].astype(np.float32))
            inp.dof_pred.assign(target[rows_].astype(np.float32))
            solve(model, data, params, scratch)
            theta[part] = data.dof.numpy()[:n]
        return energy

    chains = limb_chains(skel) if s.limb_flips else []
    seen = np.flatnonzero(w.sum(1) > 0)
    sizes = np.array([g.size for _, _, g in rows])[slot_track[seen]]
    # Each track piece's observed frames, in order (slots are laid out piece after piece).
    pieces = np.split(np.arange(len(seen)), np.flatnonzero(np.diff(slot_track[seen])) + 1)

    def flip_limbs() -> None:
        """Each observed frame solved from its own pose and from every mirrored limb, all alike (no motion term);
        per track piece, the choice that explains its frames best with few changes replaces the poses."""
        alts, deep = mirrored_limbs(skel, theta[seen], sizes, base[seen], chains)  # [n, A, D], [n, A]
        starts = np.concatenate([theta[seen][:, None], alts], axis=1)  # variant 0: the pose itself
        V = starts.shape[1]
        solve_it = np.concatenate([np.ones((len(seen), 1), dtype=bool), deep], axis=1).ravel()
        flat = starts.reshape(-1, D).copy()
        e = np.full(len(flat), -np.inf)
        part = flat[solve_it]
        e[solve_it] = run(np.repeat(seen, V)[solve_it], None, None, start=part)
        flat[solve_it] = part
        e = e.reshape(-1, V)
        e = np.where(np.isfinite(e), e, e[:, :1])  # a segment near the image plane: its mirror is the pose itself
        gain = (e - e[:, :1]) / np.maximum(w[seen].sum(1), 1e-9)[:, None]  # per Σw, against the pose's own
        gain[:, 1:] -= s.flip_margin
        pick = np.zeros(len(seen), dtype=np.int64)
        for at in pieces:
            pick[at] = _piecewise_choice(gain[at], s.flip_switch)
        better = pick > 0
        chosen = flat.reshape(-1, V, D)[np.flatnonzero(better), pick[better]]
        chosen[:, scale] = theta[seen[better]][:, scale]  # the person's one set of segment lengths is kept
        theta[seen[better]] = chosen

    wsum = w.sum(1)
    alpha = s.weight_translation / s.weight
    kappa = model.arrays.dof_smooth.numpy().astype(np.float64)
    kappa = np.where(translation, alpha * kappa, kappa)  # the acceleration term's per-DOF weights (× λ)
    free = np.flatnonzero(~scale)  # per frame; the segment lengths are the person's, one set per piece
    sidx = np.flatnonzero(scale)
    lower, upper = model.arrays.dof_lower.numpy(), model.arrays.dof_upper.numpy()
    # The global step also moves the piece's one set of segment scales, estimated over all its frames at once (a
    # bundle adjustment) where the tracker estimates them over the frames (TrackerConfig.segment_memory). Every
    # frame's energy holds the table's prior on the scales, so over W frames it would count W times; the step's
    # objective counts it once and, as online, adds the table as ``segment_prior_frames`` frames of evidence (each
    # scale's information per frame times that). The stature block (``TrackerConfig.stature_prior``) keeps its
    # weight in every frame: the stature is the size's (the ground plane's), which the limbs cannot check —
    # counted once, the 15 scenes' heights went 30 → 33 mm off (behind 9 → 31).
    joint_scales = s.scales and tracker._segment_info is not None and len(sidx) > 0
    if joint_scales:
        Q = np.diag(model.arrays.dof_prior.numpy()[sidx].astype(np.float64))
        table = tracker.config.segment_prior_frames * tracker._segment_info.astype(np.float64)

    def scale_correction(sc: np.ndarray, W: int) -> float:
        """What the step's objective adds to the W frames' summed energies at segment scales ``sc``: the table's prior
        counted once instead of W times, the table as evidence."""
        return float(-(W - 1) * sc @ Q @ sc + table @ sc**2)

    def global_step() -> None:
        """One Gauss–Newton step of the whole objective per track piece (or window of GLOBAL_WINDOW frames, the
        frames outside held): every frame's linearised energy and the acceleration terms solved together as one
        banded system per window, the step halved (up to twice) until the window's objective falls, else dropped.
        The linearisations and energies of up to GLOBAL_BATCH frames are computed in one batched run."""
        # A piece's windows go in successive batches (first windows, second windows, ...), so that each sees its
        # neighbour's step taken before its own objective is measured.
        by_round: dict[int, list[tuple[int, int, int, int]]] = {}
        for i, (_, seq, _) in enumerate(rows):
            for r, w0 in enumerate(range(0, len(seq), GLOBAL_WINDOW)):
                by_round.setdefault(r, []).append((first[i], len(seq), w0, min(len(seq), w0 + GLOBAL_WINDOW)))
        for windows in by_round.values():
            batch: list[tuple[int, int, int, int]] = []
            for k, win in enumerate(windows):
                batch.append(win)
                if k + 1 == len(windows) or sum(w1 - w0 for _, _, w0, w1 in batch) + (
                        windows[k + 1][3] - windows[k + 1][2]) > GLOBAL_BATCH:  # fmt: skip
                    _global_batch(batch)
                    batch = []

    def _global_batch(windows: list[tuple[int, int, int, int]]) -> None:
        """The global step of ``windows`` (first slot of the piece, its length, window start, window end), their
        frames linearised and evaluated together."""
        idx = np.concatenate([f0 + np.arange(w0, w1) for f0, _, w0, w1 in windows])
        at = np.cumsum([0] + [w1 - w0 for _, _, w0, w1 in windows])
        g, H = np.zeros((len(idx), D), np.float32), np.zeros((len(idx), D, D), np.float32)
        e0 = run(idx, None, None, lin=(theta[idx], g, H))
        kf = s.weight * kappa[free]
        Df = len(free)
        diag = np.arange(Df)
        todo = []  # (window, its rows in idx, its acceleration terms' centres, its step [W, Df], objective now)
        for k, (f0, T, w0, w1) in enumerate(windows):
            rows_ = np.arange(at[k], at[k + 1])
            c = np.arange(max(1, w0 - 1), min(T - 2, w1) + 1)  # acceleration terms that hold a window frame
            piece = theta[f0 : f0 + T]
            acc = (piece[c - 1] - 2.0 * piece[c] + piece[c + 1])[:, free]
            Hf = H[rows_][:, free][:, :, free].astype(np.float64)
            Hf[:, diag, diag] = Hf[:, diag, diag] * (1.0 + GLOBAL_DAMPING) + 1e-6
            ab, rhs = _banded_system(Hf, g[rows_][:, free].astype(np.float64), acc, c - w0, kf)
            W = w1 - w0
            # (A piece longer than a window keeps its scales: its windows would share them.)
            whole = joint_scales and w0 == 0 and w1 == T
            sc0 = theta[f0, sidx].astype(np.float64) if whole else None
            try:
                if whole:
                    step, dscale = _bordered_step(ab, rhs, H[rows_], g[rows_], free, sidx, Q, table, sc0, W)
                else:
                    step = solveh_banded(ab, rhs.reshape(-1), lower=True).reshape(W, Df)
                    dscale = None
            except (LinAlgError, ValueError):
                continue
            phi0 = float((wsum[idx[rows_]] - e0[rows_]).sum() + (kf * acc**2).sum())
            if whole:
                phi0 += scale_correction(sc0, W)
            todo.append((k, rows_, c, step, phi0, dscale))
        for frac in (1.0, 0.5, 0.25):
            if not todo:
                break
            trials, poses = [], []
            for t in todo:
                f0, T, w0, w1 = windows[t[0]]
                trial = theta[f0 : f0 + T].copy()
                trial[w0:w1, free] = np.clip(trial[w0:w1, free] + frac * t[3], lower[free], upper[free])
                if t[5] is not None:
                    trial[:, sidx] = np.clip(trial[0, sidx] + frac * t[5], lower[sidx], upper[sidx])
                trials.append(trial)
                poses.append(trial[w0:w1])
            rows_all = np.concatenate([t[1] for t in todo])
            poses = np.concatenate(poses)
            e1 = np.zeros(len(idx))
            e1[rows_all] = run(idx[rows_all], None, None, lin=(poses, None, None))
            left = []
            for t, trial in zip(todo, trials, strict=True):
                k, rows_, c, _, phi0, dscale = t
                f0, _, w0, w1 = windows[k]
                acc = (trial[c - 1] - 2.0 * trial[c] + trial[c + 1])[:, free]
                phi1 = float((wsum[idx[rows_]] - e1[rows_]).sum() + (kf * acc**2).sum())
                if dscale is not None:
                    phi1 += scale_correction(trial[0, sidx].astype(np.float64), w1 - w0)
                if phi1 < phi0:
                    theta[f0 + w0 : f0 + w1] = trial[w0:w1]
                else:
                    left.append(t)
            todo = left

    rounds = max(1, s.flip_rounds) if chains else 0
    flip_before = {k * s.sweeps // rounds for k in range(rounds)}  # the sweeps a round of limb flips precedes
    total = progress_units(s, skel)
    done = 0
    for sweep in range(max(s.sweeps, 1 if rounds else 0)):
        if sweep in flip_before:
            flip_limbs()
            done += FLIP_UNITS
            if progress is not None:
                progress(done, total)
        if sweep >= s.sweeps:  # no sweeps asked for: the limbs alone
            break
        if sweep in s.global_steps:
            global_step()
            done += GLOBAL_UNITS
            if progress is not None:
                progress(done, total)
        for colour in range(3):
            active = (slot_t % 3) == colour
            c = np.zeros(N)
            m = theta.copy()
            for i, (_, seq, _) in enumerate(rows):
                sl = np.arange(first[i], first[i] + len(seq))
                t = slot_t[sl][active[sl]]
                ci, mi = _acceleration_targets(theta[sl], t)
                c[sl[t]], m[sl[t]] = ci, mi
            m[:, scale] = theta[:, scale]  # segment lengths stay the person's
            # The root's lighter weight α·λ through its target: with m' = θ + α(m − θ) the term λc‖θ − m'‖² has, at
            # the sweeps' fixed point (θ unchanged), the stationarity of α·λc‖θ − m‖² (smooth_w is per person).
            m[:, translation] = theta[:, translation] + alpha * (m[:, translation] - theta[:, translation])
            run(np.flatnonzero(active), s.weight * c, m)
            done += 1
        if progress is not None:
            progress(done, total)
    if s.sweeps in s.global_steps:
        global_step()
        done += GLOBAL_UNITS
        if progress is not None:
            progress(done, total)
    # The refined poses' joints and reprojections.
    joints, kp = np.zeros((N, skel.joint_count, 3)), np.zeros((N, K, 2))
    run(np.arange(N), None, None)
    out_states = [list(fs) for fs in states]
    for i, (_, seq, g) in enumerate(rows):
        size = g.size
        for j, (fi, k) in enumerate(seq):
            n = first[i] + j
            old = out_states[fi][k]
            res = np.linalg.norm(kp[n] - obs[n], axis=1)
            res[w[n] <= 0] = np.nan
            out_states[fi][k] = replace(
                old,
                size=size,
                stature=float(skel.stature(size, theta[n])),
                dof=theta[n].copy(),
                joints_cam=joints[n].copy(),
                joints_world=cam.cam_to_world(joints[n]) if cam.has_extrinsics else None,
                keypoints_2d=kp[n].copy(),
                joint_quats=None,  # the refined pose's orientations are not computed here
                residuals=res if old.status != TrackStatus.LOST else old.residuals,
            )
    return out_states
