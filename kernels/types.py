"""The arrays the kernels work on: the Model (the kinematic tree, shared by all persons) and the per-person Data.

Sizes: ``P`` person capacity, ``J`` joints, ``D`` degrees of freedom, ``K`` keypoints of the active layout, ``C``
the longest keypoint chain (the DOFs that move one keypoint).

The root is joint 0; its first three DOFs are translations along the camera axes [m]; joint DOFs are rotations
[rad] about a unit axis of the joint's parent frame, applied in DOF order; segment-scale DOFs θ make the bones of
their group (1 + θ) times their rest length.

Kernels take whole groups of arrays as Warp structs: ``model: ModelArrays`` and ``inputs_in: PersonInputs`` are
only read; a struct or array named ``..._out`` is written (and may be read back by the same kernel); ``..._in``
is read only. The Python wrappers :class:`Model` and :class:`Data` carry the structs with their sizes.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import warp as wp


class DofKind(IntEnum):
    """What a degree of freedom moves: the one definition, used by the skeleton files and the kernels."""

    ROTATION = 0
    TRANSLATION = 1
    SCALE = 2


DOF_ROTATION = wp.constant(int(DofKind.ROTATION))
DOF_TRANSLATION = wp.constant(int(DofKind.TRANSLATION))
DOF_SCALE = wp.constant(int(DofKind.SCALE))


@wp.struct
class ModelArrays:
    """The kinematic tree and keypoint attachment, identical for every person (read by every kernel).

    joint_parent: parent joint, -1 for the root, [J] int. joint_dof_start / joint_dof_count: first DOF and number
    of rotation/translation DOFs of each joint, [J] int. joint_scale_dof: scale DOF of the bone ending at each
    joint, -1 for none, [J] int. dof_kind: :class:`DofKind`, [D] int. dof_axis: rotation axis in the parent frame
    (translations: camera axis), [D] vec3. dof_lower / dof_upper: limits [rad or m], [D]. dof_smooth: per-DOF
    weight of the smoothness term [1/rad² or 1/m²], [D]. dof_prior: per-DOF weight of the pose prior
    E_P = Σ_d prior_d·θ_d² [1/rad²], [D]. kp_joint: joint carrying each keypoint, [K] int. kp_chain_dof: the DOFs
    that move each keypoint, from its joint up to the root (rotations/translations of a joint, then its bone's
    scale), -1 after the end, [K, C] int. kp_chain_joint: the joint of each chain entry, [K, C] int.
    kp_contact_row: for the keypoints that touch the floor when the object stands (feet), their row in the tiled
    solver's residual stack (2K, 2K + 1, ...), -1 for the others, [K] int.

    The learned pose prior (a Gaussian mixture, :mod:`wtrack.prior`; K_P = 0 components where there is none):
    prior_dof: the DOFs it covers, ascending, [n] int. prior_mean: component means in DOF space [rad], [K_P, D]
    (0 outside prior_dof). prior_prec: precisions times the prior's weight, in DOF space [1/rad²],
    [K_P, T, T] with T = max(D, 64) (zero-padded, so a 64-wide tile loads it; 0 outside prior_dof). prior_const:
    each component's constant c_k times the weight, [K_P]. prior_nbr: for each covered DOF i (an index into
    prior_dof), the indices j whose precision entry is non-zero in some component, ascending and including i, -1
    after the end, [n, n] int; prior_nbr_n: their count, [n]; prior_nbr_lower: how many of them are ≤ i, [n];
    prior_index: each DOF's index into prior_dof, -1 where it is not covered, [D] int. The kernels sum the
    quadratic over these only: a prior whose precision is block-diagonal (the pose block and the stature prior's
    block over the segment scales) costs the blocks' n², not the whole.
    """

    joint_parent: wp.array(dtype=int)
    joint_dof_start: wp.array(dtype=int)
    joint_dof_count: wp.array(dtype=int)
    joint_scale_dof: wp.array(dtype=int)
    dof_kind: wp.array(dtype=int)
    dof_axis: wp.array(dtype=wp.vec3)
    dof_lower: wp.array(dtype=float)
    dof_upper: wp.array(dtype=float)
    dof_smooth: wp.array(dtype=float)
    dof_prior: wp.array(dtype=float)
    kp_joint: wp.array(dtype=int)
    kp_chain_dof: wp.array2d(dtype=int)
    kp_chain_joint: wp.array2d(dtype=int)
    kp_contact_row: wp.array(dtype=int)
    prior_dof: wp.array(dtype=int)
    prior_mean: wp.array2d(dtype=float)
    prior_prec: wp.array3d(dtype=float)
    prior_const: wp.array(dtype=float)
    prior_nbr: wp.array2d(dtype=int)
    prior_nbr_n: wp.array(dtype=int)
    prior_nbr_lower: wp.array(dtype=int)
    prior_index: wp.array(dtype=int)


PRIOR_TILE = 64
"""Padded size of ``prior_prec`` (the tiled solver's tile size)."""


@wp.struct
class PersonInputs:
    """What the kernels read for each person: the personalised skeleton and this frame's observations, all [P, ...].

    bone_offset: rest offset of each joint from its parent, parent frame [m], [P, J] vec3. kp_offset: keypoint
    offset in its joint's frame [m], [P, K] vec3. root_base: constant rotation body → camera, [P] quat (x, y, z, w).
    camera: pinhole intrinsics (fx, fy, cx, cy) [px], [P] vec4. active: 1 for slots to compute, 0 for slots left
    untouched, [P] int. obs_px: observed (undistorted) keypoints [px], [P, K] vec2. obs_w: keypoint confidences,
    0 for missing, [P, K]. sigma: width of the Gaussian fit term [px], [P]. sigma_start: σ at the first solver
    iteration (annealed to ``sigma``) [px], [P]. smooth_w: weight of the smoothness term (0 without history), [P].
    scale_w: a further factor on the smoothness of the segment-scale DOFs (1: as the others), [P] — the tracker's
    evidence for the person's segment lengths, which grows as frames accumulate. iterations: the most solver
    iterations person p runs this frame, capped by the launch's count; 0: the launch's count, [P] int.
    dof_pred: the motion prediction θ̂ of the pose [m, rad], [P, D]. floor: the floor plane in the camera frame,
    (n, c) with n the unit up vector: a point x is n·x + c [m] above the floor; all zero where no floor is known,
    [P] vec4. kp_floor: each contact keypoint's height above the floor when standing [m], [P, K].
    """

    bone_offset: wp.array2d(dtype=wp.vec3)
    kp_offset: wp.array2d(dtype=wp.vec3)
    root_base: wp.array(dtype=wp.quat)
    camera: wp.array(dtype=wp.vec4)
    active: wp.array(dtype=int)
    obs_px: wp.array2d(dtype=wp.vec2)
    obs_w: wp.array2d(dtype=float)
    sigma: wp.array(dtype=float)
    sigma_start: wp.array(dtype=float)
    smooth_w: wp.array(dtype=float)
    scale_w: wp.array(dtype=float)
    iterations: wp.array(dtype=int)
    dof_pred: wp.array2d(dtype=float)
    floor: wp.array(dtype=wp.vec4)
    kp_floor: wp.array2d(dtype=float)


@wp.struct
class Kinematics:
    """Forward kinematics of every person, camera frame, [P, ...] (written by FK, read by the Jacobians).

    joint_pos: joint positions [m], [P, J] vec3. joint_rot: joint orientations (body to camera), [P, J] quat.
    dof_axis: each DOF's axis in the camera frame, [P, D] vec3. dof_pivot: the point it turns about [m], [P, D] vec3.
    """

    joint_pos: wp.array2d(dtype=wp.vec3)
    joint_rot: wp.array2d(dtype=wp.quat)
    dof_axis: wp.array2d(dtype=wp.vec3)
    dof_pivot: wp.array2d(dtype=wp.vec3)


@wp.struct
class LMScratch:
    """Solver scratch, [P, ...] (T ≥ D is the padded system size: D per thread, the tile size with tiles).

    best: best pose so far [P, D]. prior_k: the learned prior's component this frame [P] int. prior_cost: with
    tiles, each component's quadratic at the pose being evaluated, summed in parallel [P, K_P]. step: the last
    solved step [P, T]. grad: g = ½∇F [P, T]. hess: H [P, T, T]
    (lower triangle per thread, full with tiles). chol: its Cholesky factor (per thread only, else [0, T, T]).
    rows: a keypoint's compact Jacobian rows [P, C] vec2. kp_r2 / best_r2: squared reprojection errors [px²] at the
    candidate and at the best pose [P, K]. lam: damping λ [P]. prior_best: the best pose's σ-independent cost [P].
    accept: 1 where the last step was accepted (the system must be rebuilt) [P] int. ran: the last iteration person p
    evaluated in the last solve (its count, or fewer where it stopped early) [P] int. sigma_lin: σ of the next
    linearisation [px] [P]. With tiles: jw, rw: the IRLS-weighted Jacobian √ω·J [P, T, T] and residuals √ω·r
    [P, T]; prior_h, prior_g: diagonal and gradient of the DOF terms [P, T]; hess then holds JᵀJ plus the learned
    prior's precision, without prior_h, and hdiag the diagonal of the whole H [P, T]; prior_prec: the model's
    precisions with one all-zero component appended (the one persons without a prior load) [K_P + 1, T, T], and
    prior_diag their diagonals [K_P + 1, T]. Per thread these are [0, ...].
    """

    best: wp.array2d(dtype=float)
    prior_k: wp.array(dtype=int)
    prior_cost: wp.array2d(dtype=float)
    step: wp.array2d(dtype=float)
    grad: wp.array2d(dtype=float)
    hess: wp.array3d(dtype=float)
    chol: wp.array3d(dtype=float)
    rows: wp.array2d(dtype=wp.vec2)
    kp_r2: wp.array2d(dtype=float)
    best_r2: wp.array2d(dtype=float)
    lam: wp.array(dtype=float)
    prior_best: wp.array(dtype=float)
    accept: wp.array(dtype=int)
    ran: wp.array(dtype=int)
    sigma_lin: wp.array(dtype=float)
    jw: wp.array3d(dtype=float)
    rw: wp.array2d(dtype=float)
    prior_h: wp.array2d(dtype=float)
    prior_g: wp.array2d(dtype=float)
    hdiag: wp.array2d(dtype=float)
    prior_prec: wp.array3d(dtype=float)
    prior_diag: wp.array2d(dtype=float)


def struct_arrays(s) -> dict[str, wp.array]:
    """The arrays of a Warp struct instance by field name."""
    return {name: getattr(s, name) for name in s._cls.vars}


def _sliced(s, start: int, stop: int):
    out = type(s)()
    for name, arr in struct_arrays(s).items():
        setattr(out, name, arr[start:stop])
    return out


@dataclass
class Model:
    """A kinematic tree on a device: the ``ModelArrays`` struct the kernels read, with its sizes."""

    arrays: ModelArrays
    joint_count: int
    dof_count: int
    keypoint_count: int
    chain_length: int
    """C: the most DOFs that move one keypoint."""
    contact_count: int = 0
    """Keypoints that touch the floor when standing."""

    @property
    def device(self):
        return self.arrays.joint_parent.device


@dataclass
class Data:
    """Per-person state of P slots: inputs, the pose, FK and outputs (every array [P, ...]).

    Attributes:
        inputs: :class:`PersonInputs` (read by the kernels).
        dof: the pose [m, rad], [P, D]: the solve's warm start in, its solution out.
        kin: :class:`Kinematics` at the last evaluated pose.
        kp_px: reprojected keypoints [px], [P, K] vec2.
        energy: E of Eq. 1 at the solution, [P].
    """

    inputs: PersonInputs
    dof: wp.array
    kin: Kinematics
    kp_px: wp.array
    energy: wp.array

    @property
    def person_capacity(self) -> int:
        return self.inputs.active.shape[0]

    @property
    def device(self):
        return self.inputs.active.device

    def arrays(self) -> dict[str, wp.array]:
        """Every array by a dotted name (``inputs.obs_px``, ``dof``, ...), for resizing and copying slots."""
        out = {f"inputs.{k}": v for k, v in struct_arrays(self.inputs).items()}
        out.update({f"kin.{k}": v for k, v in struct_arrays(self.kin).items()})
        out.update(dof=self.dof, kp_px=self.kp_px, energy=self.energy)
        return out

    def view(self, start: int, stop: int) -> Data:
        """Slots ``start:stop`` as a Data sharing this one's memory (a batch's sequences side by side)."""
        return Data(
            inputs=_sliced(self.inputs, start, stop),
            dof=self.dof[start:stop],
            kin=_sliced(self.kin, start, stop),
            kp_px=self.kp_px[start:stop],
            energy=self.energy[start:stop],
        )


@dataclass
class SolveParams:
    """Scalar settings of a batched solve.

    Attributes:
        method: ``"lm"`` (Levenberg–Marquardt/IRLS) or ``"gradient"`` (the paper's gradient ascent).
        iterations: solver iterations per frame (fixed, so the solve can be captured in a CUDA graph).
        w_limit: weight w_L of the joint-limit term E_L.
        w_pose: weight w_P of the pose prior E_P (not in the paper; 0 reproduces Eq. 1).
        lm_lambda: initial Levenberg–Marquardt damping (relative to the diagonal).
        step: gradient-ascent step, a fraction of the Jacobi-preconditioned Newton step.
        w_floor: weight of the floor-penetration term E_F = Σ_feet min(0, h)² [1/m²] (h: height above standing).
        w_contact: weight of the floor-contact term E_C = h_low² [1/m²]: the lowest foot point of a person stays on
            the floor (it pins the body's distance along the viewing ray); neither is in the paper.
    """

    method: str = "lm"
    iterations: int = 10
    w_limit: float = 0.1
    w_pose: float = 0.0
    lm_lambda: float = 1.0e-2
    step: float = 0.5
    w_floor: float = 0.0
    w_contact: float = 0.0

    def __post_init__(self) -> None:
        if self.method not in ("lm", "gradient"):
            raise ValueError(f"SolveParams.method must be 'lm' or 'gradient', got {self.method!r}")
        if self.iterations < 0:
            raise ValueError(f"SolveParams.iterations must be >= 0, got {self.iterations}")


def keypoint_chains(
    joint_parent: np.ndarray,
    joint_dof_start: np.ndarray,
    joint_dof_count: np.ndarray,
    joint_scale_dof: np.ndarray,
    kp_joint: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The DOFs (and their joints) that move each keypoint, [K, C] each, padded with -1.

    The order is the walk from the keypoint's joint to the root: a joint's rotations/translations, then the scale
    of the bone ending at it. A scale shared by several bones of one chain appears once per bone (the Jacobian
    adds their columns).
    """
    chains = []
    for j0 in kp_joint:
        entries, j = [], int(j0)
        while j >= 0:
            entries += [(d, j) for d in range(joint_dof_start[j], joint_dof_start[j] + joint_dof_count[j])]
            if joint_scale_dof[j] >= 0:
                entries.append((int(joint_scale_dof[j]), j))
            j = int(joint_parent[j])
        chains.append(entries)
    C = max([len(c) for c in chains] + [1])
    dof = np.full((len(chains), C), -1, np.int32)
    joint = np.full((len(chains), C), -1, np.int32)
    for k, c in enumerate(chains):
        for i, (d, j) in enumerate(c):
            dof[k, i], joint[k, i] = d, j
    return dof, joint


def make_model(
    joint_parent: np.ndarray,
    joint_dof_start: np.ndarray,
    joint_dof_count: np.ndarray,
    dof_kind: np.ndarray,
    dof_axis: np.ndarray,
    dof_lower: np.ndarray,
    dof_upper: np.ndarray,
    dof_smooth: np.ndarray,
    kp_joint: np.ndarray,
    *,
    dof_prior: np.ndarray | None = None,
    joint_scale_dof: np.ndarray | None = None,
    kp_contact: np.ndarray | None = None,
    pose_prior: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    device: wp.context.Devicelike = None,
) -> Model:
    """Build a Model on ``device`` from NumPy arrays (shapes as in :class:`ModelArrays`; ``kp_contact``: which
    keypoints touch the floor when standing, [K] bool).

    ``pose_prior``: (dof indices [n], means [K_P, n] [rad], weighted precisions [K_P, n, n], weighted constants
    [K_P]) of a Gaussian-mixture pose prior, or None."""
    parent = np.asarray(joint_parent, dtype=np.int32)
    if parent.ndim != 1 or parent[0] != -1 or np.any(parent[1:] >= np.arange(1, len(parent))):
        raise ValueError("joint_parent must be 1-D, topological, with parent[0] == -1")
    kind = np.asarray(dof_kind, np.int32)
    if np.any(kind[:3] != DofKind.TRANSLATION):
        raise ValueError("the first three DOFs must be the root's translations")
    D = len(kind)
    start = np.asarray(joint_dof_start, np.int32)
    count = np.asarray(joint_dof_count, np.int32)
    scale = np.asarray(joint_scale_dof if joint_scale_dof is not None else np.full(len(parent), -1), np.int32)
    kpj = np.asarray(kp_joint, np.int32)
    chain_dof, chain_joint = keypoint_chains(parent, start, count, scale, kpj)

    def arr(a, dtype):
        return wp.array(np.asarray(a), dtype=dtype, device=device)

    m = ModelArrays()
    m.joint_parent = arr(parent, wp.int32)
    m.joint_dof_start = arr(start, wp.int32)
    m.joint_dof_count = arr(count, wp.int32)
    m.joint_scale_dof = arr(scale, wp.int32)
    m.dof_kind = arr(kind, wp.int32)
    m.dof_axis = arr(np.asarray(dof_axis, np.float32).reshape(-1, 3), wp.vec3)
    m.dof_lower = arr(np.asarray(dof_lower, np.float32), wp.float32)
    m.dof_upper = arr(np.asarray(dof_upper, np.float32), wp.float32)
    m.dof_smooth = arr(np.asarray(dof_smooth, np.float32), wp.float32)
    m.dof_prior = arr(np.asarray(dof_prior if dof_prior is not None else np.zeros(D), np.float32), wp.float32)
    m.kp_joint = arr(kpj, wp.int32)
    m.kp_chain_dof = arr(chain_dof, wp.int32)
    m.kp_chain_joint = arr(chain_joint, wp.int32)
    contact = np.zeros(len(kpj), bool) if kp_contact is None else np.asarray(kp_contact, bool)
    m.kp_contact_row = arr(np.where(contact, 2 * len(kpj) + np.cumsum(contact) - 1, -1), wp.int32)
    T = max(D, PRIOR_TILE)
    if pose_prior is None:
        idx, mean, prec, const = np.zeros(0, np.int32), np.zeros((0, D)), np.zeros((0, T, T)), np.zeros(0)
    else:
        idx = np.asarray(pose_prior[0], np.int32)
        if np.any(np.diff(idx) <= 0) or (len(idx) and (idx[0] < 0 or idx[-1] >= D)):
            raise ValueError("pose_prior DOF indices must be ascending and within the DOFs")
        Kp = len(pose_prior[3])
        mean = np.zeros((Kp, D))
        mean[:, idx] = pose_prior[1]
        prec = np.zeros((Kp, T, T))
        prec[:, idx[:, None], idx[None, :]] = pose_prior[2]
        const = np.asarray(pose_prior[3])
    m.prior_dof = arr(idx, wp.int32)
    m.prior_mean = arr(np.asarray(mean, np.float32).reshape(-1, D), wp.float32)
    m.prior_prec = arr(np.asarray(prec, np.float32).reshape(-1, T, T), wp.float32)
    m.prior_const = arr(np.asarray(const, np.float32), wp.float32)
    n = len(idx)
    nz = np.any(np.asarray(prec)[:, idx[:, None], idx[None, :]] != 0.0, axis=0) | np.eye(n, dtype=bool)
    nbr = np.full((max(n, 1), max(n, 1)), -1, np.int32)
    for i in range(n):
        js = np.flatnonzero(nz[i])
        nbr[i, : len(js)] = js
    m.prior_nbr = arr(nbr, wp.int32)
    m.prior_nbr_n = arr(nz.sum(1).astype(np.int32), wp.int32)
    m.prior_nbr_lower = arr(np.array([int(nz[i, : i + 1].sum()) for i in range(n)], np.int32), wp.int32)
    index = np.full(D, -1, np.int32)
    index[idx] = np.arange(n)
    m.prior_index = arr(index, wp.int32)
    return Model(m, len(parent), D, len(kpj), chain_dof.shape[1], int(contact.sum()))


def make_data(model: Model, person_capacity: int, device: wp.context.Devicelike = None) -> Data:
    """Allocate zeroed Data for ``person_capacity`` slots (all inactive, identity root_base, σ = 10 px)."""
    P, J, D, K = person_capacity, model.joint_count, model.dof_count, model.keypoint_count

    def z(shape, dtype):
        return wp.zeros(shape, dtype=dtype, device=device)

    inp = PersonInputs()
    inp.bone_offset = z((P, J), wp.vec3)
    inp.kp_offset = z((P, K), wp.vec3)
    inp.root_base = wp.array(np.tile(np.array([0, 0, 0, 1], np.float32), (P, 1)), dtype=wp.quat, device=device)
    inp.camera = z(P, wp.vec4)
    inp.active = z(P, wp.int32)
    inp.obs_px = z((P, K), wp.vec2)
    inp.obs_w = z((P, K), wp.float32)
    inp.sigma = wp.full(P, 10.0, dtype=wp.float32, device=device)
    inp.sigma_start = wp.full(P, 10.0, dtype=wp.float32, device=device)
    inp.smooth_w = z(P, wp.float32)
    inp.scale_w = wp.full(P, 1.0, dtype=wp.float32, device=device)
    inp.iterations = z(P, wp.int32)
    inp.dof_pred = z((P, D), wp.float32)
    inp.floor = z(P, wp.vec4)
    inp.kp_floor = z((P, K), wp.float32)
    kin = Kinematics()
    kin.joint_pos = z((P, J), wp.vec3)
    kin.joint_rot = z((P, J), wp.quat)
    kin.dof_axis = z((P, D), wp.vec3)
    kin.dof_pivot = z((P, D), wp.vec3)
    return Data(inputs=inp, dof=z((P, D), wp.float32), kin=kin, kp_px=z((P, K), wp.vec2), energy=z(P, wp.float32))
