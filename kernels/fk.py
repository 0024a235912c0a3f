"""Forward kinematics, batched over persons: joint positions and orientations in the camera frame."""

from __future__ import annotations

import warp as wp

from .types import Data, Model


@wp.func
def fk_person(
    p: int,
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_axis: wp.array[wp.vec3],
    # Data in:
    bone_offset: wp.array2d[wp.vec3],
    root_base: wp.array[wp.quat],
    dof: wp.array2d[float],
    # Data out:
    joint_pos_out: wp.array2d[wp.vec3],
    joint_rot_out: wp.array2d[wp.quat],
    dof_axis_out: wp.array2d[wp.vec3],
    dof_pivot_out: wp.array2d[wp.vec3],
):
    """FK of one person; also records each DOF's camera-frame axis and pivot for the analytic Jacobian."""
    for j in range(joint_parent.shape[0]):
        par = joint_parent[j]
        start = joint_dof_start[j]
        count = joint_dof_count[j]
        rot = root_base[p]
        pos = wp.vec3(0.0)
        if par < 0:
            # The root's translations live on the camera axes; its rotations follow.
            pos = wp.vec3(dof[p, 0], dof[p, 1], dof[p, 2])
            for t in range(3):
                dof_axis_out[p, t] = dof_axis[t]
                dof_pivot_out[p, t] = pos
            start = start + 3
            count = count - 3
        else:
            rot = joint_rot_out[p, par]
            bone = bone_offset[p, j]
            sd = joint_scale_dof[j]
            if sd >= 0:
                bone = bone * (1.0 + dof[p, sd])
            pos = joint_pos_out[p, par] + wp.quat_rotate(rot, bone)
        # At most three rotations per joint: unrolled so the tape sees no loop-carried variable.
        for k in range(wp.static(3)):
            if k < count:
                d = start + k
                axis = dof_axis[d]
                dof_axis_out[p, d] = wp.quat_rotate(rot, axis)
                dof_pivot_out[p, d] = pos
                rot = rot * wp.quat_from_axis_angle(axis, dof[p, d])
        joint_pos_out[p, j] = pos
        joint_rot_out[p, j] = rot


@wp.kernel
def _fk(
    # Model:
    joint_parent: wp.array[int],
    joint_dof_start: wp.array[int],
    joint_dof_count: wp.array[int],
    joint_scale_dof: wp.array[int],
    dof_axis: wp.array[wp.vec3],
    # Data in:
    active: wp.array[int],
    bone_offset: wp.array2d[wp.vec3],
    root_base: wp.array[wp.quat],
    dof: wp.array2d[float],
    # Data out:
    joint_pos_out: wp.array2d[wp.vec3],
    joint_rot_out: wp.array2d[wp.quat],
    dof_axis_out: wp.array2d[wp.vec3],
    dof_pivot_out: wp.array2d[wp.vec3],
):
    p = wp.tid()
    if active[p] == 0:
        return
    fk_person(
        p,
        joint_parent,
        joint_dof_start,
        joint_dof_count,
        joint_scale_dof,
        dof_axis,
        bone_offset,
        root_base,
        dof,
        joint_pos_out,
        joint_rot_out,
        dof_axis_out,
        dof_pivot_out,
    )


def forward_kinematics(model: Model, data: Data, dof: wp.array | None = None) -> None:
    """Joint positions and orientations of every active person into ``data.joint_pos`` / ``data.joint_rot``.

    Args:
        dof: pose parameters [P, D] to evaluate instead of ``data.dof`` (for instance ``data.dof_pred``).
    """
    wp.launch(
        _fk,
        dim=data.person_capacity,
        inputs=[
            model.joint_parent,
            model.joint_dof_start,
            model.joint_dof_count,
            model.joint_scale_dof,
            model.dof_axis,
            data.active,
            data.bone_offset,
            data.root_base,
            data.dof if dof is None else dof,
        ],
        outputs=[data.joint_pos, data.joint_rot, data.dof_axis_w, data.dof_pivot_w],
        device=data.active.device,
    )
