"""Forward kinematics, batched over persons: joint positions and orientations in the camera frame."""

from __future__ import annotations

import warp as wp

from .types import Data, Kinematics, Model, ModelArrays, PersonInputs

wp.set_module_options({"enable_backward": False})  # never differentiated: half the compile time


@wp.func
def fk_person(p: int, model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float),
              kin_out: Kinematics):  # fmt: skip
    """FK of person p at pose ``dof_in[p]``; also records each DOF's camera-frame axis and pivot (Jacobians)."""
    for j in range(model.joint_parent.shape[0]):
        par = model.joint_parent[j]
        start = model.joint_dof_start[j]
        count = model.joint_dof_count[j]
        rot = inputs_in.root_base[p]
        pos = wp.vec3(0.0)
        if par < 0:
            # The root's translations live on the camera axes; its rotations follow.
            pos = wp.vec3(dof_in[p, 0], dof_in[p, 1], dof_in[p, 2])
            for t in range(3):
                kin_out.dof_axis[p, t] = model.dof_axis[t]
                kin_out.dof_pivot[p, t] = pos
            start = start + 3
            count = count - 3
        else:
            rot = kin_out.joint_rot[p, par]
            bone = inputs_in.bone_offset[p, j]
            sd = model.joint_scale_dof[j]
            if sd >= 0:
                bone = bone * (1.0 + dof_in[p, sd])
            pos = kin_out.joint_pos[p, par] + wp.quat_rotate(rot, bone)
        for k in range(wp.static(3)):  # at most three rotations per joint
            if k < count:
                d = start + k
                axis = model.dof_axis[d]
                kin_out.dof_axis[p, d] = wp.quat_rotate(rot, axis)
                kin_out.dof_pivot[p, d] = pos
                rot = rot * wp.quat_from_axis_angle(axis, dof_in[p, d])
        kin_out.joint_pos[p, j] = pos
        kin_out.joint_rot[p, j] = rot


@wp.kernel
def _fk(model: ModelArrays, inputs_in: PersonInputs, dof_in: wp.array2d(dtype=float), kin_out: Kinematics):
    p = wp.tid()
    if inputs_in.active[p] == 0:
        return
    fk_person(p, model, inputs_in, dof_in, kin_out)


def forward_kinematics(model: Model, data: Data, dof: wp.array | None = None) -> None:
    """Joint positions and orientations of every active person into ``data.kin``.

    Args:
        dof: pose parameters [P, D] to evaluate instead of ``data.dof`` (for instance ``data.inputs.dof_pred``).
    """
    wp.launch(
        _fk,
        dim=data.person_capacity,
        inputs=[model.arrays, data.inputs, data.dof if dof is None else dof],
        outputs=[data.kin],
        device=data.device,
    )
