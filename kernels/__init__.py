"""Batched Warp kernels of wtrack: one module per pipeline stage, each with its public launcher.

Arrays are persons first (``[person_capacity, ...]``); inactive slots (``active[p] == 0``) are never written.
Nothing here imports the ``wtrack`` controller: the kernels know joints, keypoints and cameras, not people.
"""

from .energy import energy, energy_gradient, energy_gradient_tape
from .fk import forward_kinematics
from .jacobian import residual_jacobian
from .projection import project_keypoints
from .solve import solve_gradient_ascent, solve_lm
from .solve_tiled import solve_lm_tiled
from .types import Data, Model, SolveParams, make_data, make_model

__all__ = [
    "Data",
    "Model",
    "SolveParams",
    "energy",
    "energy_gradient",
    "energy_gradient_tape",
    "forward_kinematics",
    "make_data",
    "make_model",
    "project_keypoints",
    "residual_jacobian",
    "solve_gradient_ascent",
    "solve_lm",
    "solve_lm_tiled",
]
