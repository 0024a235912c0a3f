"""Model (the kinematic tree, shared by all persons) and Data (per-person state and scratch) for the kernels.

Sizes: ``P`` person capacity, ``J`` joints, ``D`` degrees of freedom, ``K`` keypoints of the active layout.
The root is joint 0; its first three DOFs are translations along the camera axes [m]; joint DOFs are rotations
[rad] about a unit axis of the joint's parent frame, applied in DOF order; segment-scale DOFs θ make the bones of
their group (1 + θ) times their rest length.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import warp as wp

DOF_ROTATION = 0
DOF_TRANSLATION = 1
DOF_SCALE = 2


@dataclass
class Model:
    """The kinematic tree and keypoint attachment, identical for every person.

    Attributes:
        joint_parent: parent joint, -1 for the root, shape [J], int.
        joint_dof_start: first DOF of each joint, shape [J], int.
        joint_dof_count: number of rotation/translation DOFs of each joint, shape [J], int.
        joint_scale_dof: the scale DOF of the bone ending at each joint, -1 for none, shape [J], int.
        dof_kind: DOF_ROTATION, DOF_TRANSLATION or DOF_SCALE, shape [D], int.
        dof_axis: rotation axis in the parent frame (translations: camera axis), shape [D], vec3.
        dof_lower: lower limit [rad or m], shape [D], float.
        dof_upper: upper limit [rad or m], shape [D], float.
        dof_smooth: per-DOF weight of the smoothness term [1/rad² or 1/m²], shape [D], float.
        dof_prior: per-DOF weight of the pose prior E_P = Σ_d prior_d·θ_d² (0 for the root) [1/rad²], shape [D].
        kp_joint: joint carrying each keypoint, shape [K], int.
    """

    joint_parent: wp.array
    joint_dof_start: wp.array
    joint_dof_count: wp.array
    joint_scale_dof: wp.array
    dof_kind: wp.array
    dof_axis: wp.array
    dof_lower: wp.array
    dof_upper: wp.array
    dof_smooth: wp.array
    dof_prior: wp.array
    kp_joint: wp.array

    @property
    def joint_count(self) -> int:
        return self.joint_parent.shape[0]

    @property
    def dof_count(self) -> int:
        return self.dof_kind.shape[0]

    @property
    def keypoint_count(self) -> int:
        return self.kp_joint.shape[0]


@dataclass
class Data:
    """Per-person state, inputs, outputs and solver scratch; every array is [P, ...].

    Person model:
        bone_offset: rest offset of each joint from its parent, parent frame [m], shape [P, J], vec3.
        kp_offset: keypoint offset in its joint's frame [m], shape [P, K], vec3.
        root_base: constant rotation from the body frame to the camera frame, shape [P], quat (x, y, z, w).
        camera: pinhole intrinsics (fx, fy, cx, cy) [px], shape [P], vec4.
    State and inputs:
        active: 1 for slots to compute, 0 for slots left untouched, shape [P], int.
        dof: pose parameters [m, rad], shape [P, D], float.
        dof_pred: constant-velocity prediction of the pose, shape [P, D], float.
        obs_px: observed 2D keypoints (undistorted) [px], shape [P, K], vec2.
        obs_w: keypoint confidences, 0 for missing, shape [P, K], float.
        sigma: width of the Gaussian fit term [px], shape [P], float.
        sigma_start: sigma at the first solver iteration (annealed to ``sigma``) [px], shape [P], float.
        smooth_w: weight of the smoothness term per person (0 without history), shape [P], float.
    Outputs:
        joint_pos: joint positions, camera frame [m], shape [P, J], vec3.
        joint_rot: joint orientations (body to camera), shape [P, J], quat.
        kp_px: reprojected keypoints [px], shape [P, K], vec2.
        energy: energy E of Eq. 1 at the solution, shape [P], float.
    Scratch (solver and Jacobian):
        dof_axis_w, dof_pivot_w: DOF axis and pivot in the camera frame, shape [P, D], vec3.
        hess, chol: normal matrix and its factor, shape [P, D, D], float.
        grad, best, step: shape [P, D], float.
        jac_idx: shape [P, D], int; jac_row: shape [P, D], vec2.
        kp_r2, best_r2: squared reprojection errors [px²] at the candidate and at the best pose, shape [P, K].
    """

    bone_offset: wp.array
    kp_offset: wp.array
    root_base: wp.array
    camera: wp.array
    active: wp.array
    dof: wp.array
    dof_pred: wp.array
    obs_px: wp.array
    obs_w: wp.array
    sigma: wp.array
    sigma_start: wp.array
    smooth_w: wp.array
    joint_pos: wp.array
    joint_rot: wp.array
    kp_px: wp.array
    energy: wp.array
    dof_axis_w: wp.array
    dof_pivot_w: wp.array
    hess: wp.array
    chol: wp.array
    grad: wp.array
    best: wp.array
    step: wp.array
    jac_idx: wp.array
    jac_row: wp.array
    kp_r2: wp.array
    best_r2: wp.array

    @property
    def person_capacity(self) -> int:
        return self.active.shape[0]


@dataclass
class SolveParams:
    """Scalar settings of a batched solve.

    Attributes:
        iterations: solver iterations per frame (fixed, so the solve can be captured in a CUDA graph).
        w_limit: weight w_L of the joint-limit term E_L.
        w_pose: weight w_P of the pose prior E_P (not in the paper; 0 reproduces Eq. 1).
        lm_lambda: initial Levenberg–Marquardt damping (relative to the diagonal).
        step: gradient-ascent step, a fraction of the Jacobi-preconditioned Newton step.
    """

    iterations: int = 10
    w_limit: float = 0.1
    w_pose: float = 0.0
    lm_lambda: float = 1.0e-2
    step: float = 0.5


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
    dof_prior: np.ndarray | None = None,
    joint_scale_dof: np.ndarray | None = None,
    device: wp.context.Devicelike = None,
) -> Model:
    """Build a Model on ``device`` from NumPy arrays (shapes as in :class:`Model`)."""
    parent = np.asarray(joint_parent, dtype=np.int32)
    if parent.ndim != 1 or parent[0] != -1 or np.any(parent[1:] >= np.arange(1, len(parent))):
        raise ValueError("joint_parent must be 1-D, topological, with parent[0] == -1")
    if np.any(np.asarray(dof_kind)[:3] != DOF_TRANSLATION):
        raise ValueError("the first three DOFs must be the root's translations")

    def arr(a, dtype):
        return wp.array(np.asarray(a), dtype=dtype, device=device)

    return Model(
        joint_parent=arr(parent, wp.int32),
        joint_dof_start=arr(np.asarray(joint_dof_start, np.int32), wp.int32),
        joint_dof_count=arr(np.asarray(joint_dof_count, np.int32), wp.int32),
        joint_scale_dof=arr(
            np.asarray(joint_scale_dof if joint_scale_dof is not None else np.full(len(parent), -1), np.int32),
            wp.int32,
        ),
        dof_kind=arr(np.asarray(dof_kind, np.int32), wp.int32),
        dof_axis=arr(np.asarray(dof_axis, np.float32).reshape(-1, 3), wp.vec3),
        dof_lower=arr(np.asarray(dof_lower, np.float32), wp.float32),
        dof_upper=arr(np.asarray(dof_upper, np.float32), wp.float32),
        dof_smooth=arr(np.asarray(dof_smooth, np.float32), wp.float32),
        dof_prior=arr(
            np.asarray(dof_prior if dof_prior is not None else np.zeros(len(dof_kind)), np.float32), wp.float32
        ),
        kp_joint=arr(np.asarray(kp_joint, np.int32), wp.int32),
    )


def make_data(
    model: Model, person_capacity: int, device: wp.context.Devicelike = None, requires_grad: bool = False
) -> Data:
    """Allocate zeroed Data for ``person_capacity`` slots (all inactive, identity root_base)."""
    P, J, D, K = person_capacity, model.joint_count, model.dof_count, model.keypoint_count

    def z(shape, dtype, grad=False):
        return wp.zeros(shape, dtype=dtype, device=device, requires_grad=requires_grad and grad)

    data = Data(
        bone_offset=z((P, J), wp.vec3),
        kp_offset=z((P, K), wp.vec3),
        root_base=wp.array(np.tile(np.array([0, 0, 0, 1], np.float32), (P, 1)), dtype=wp.quat, device=device),
        camera=z(P, wp.vec4),
        active=z(P, wp.int32),
        dof=z((P, D), wp.float32, True),
        dof_pred=z((P, D), wp.float32),
        obs_px=z((P, K), wp.vec2),
        obs_w=z((P, K), wp.float32),
        sigma=wp.full(P, 10.0, dtype=wp.float32, device=device),
        sigma_start=wp.full(P, 10.0, dtype=wp.float32, device=device),
        smooth_w=z(P, wp.float32),
        joint_pos=z((P, J), wp.vec3, True),
        joint_rot=z((P, J), wp.quat, True),
        kp_px=z((P, K), wp.vec2, True),
        energy=z(P, wp.float32, True),
        dof_axis_w=z((P, D), wp.vec3, True),
        dof_pivot_w=z((P, D), wp.vec3, True),
        hess=z((P, D, D), wp.float32),
        chol=z((P, D, D), wp.float32),
        grad=z((P, D), wp.float32),
        best=z((P, D), wp.float32),
        step=z((P, D), wp.float32),
        jac_idx=z((P, D), wp.int32),
        jac_row=z((P, D), wp.vec2),
        kp_r2=z((P, K), wp.float32),
        best_r2=z((P, K), wp.float32),
    )
    return data


def data_arrays(data: Data) -> dict[str, wp.array]:
    """The arrays of ``data`` by field name (for resizing and copying slots)."""
    return {f.name: getattr(data, f.name) for f in fields(data)}
