"""Batched Warp kernels of wtrack: one module per pipeline stage, each with its public launcher.

    types.py       Model / Data (the arrays, as Warp structs), DofKind, SolveParams
    fk.py          forward kinematics                       forward_kinematics(model, data)
    projection.py  pinhole projection (the one depth clamp)  project_keypoints(model, data)
    jacobian.py    analytic residual Jacobian                residual_jacobian(model, data, jac)
    energy.py      the energy of Eq. 1 and 5, term by term   energy(model, data, params)
    lm.py          the solver iteration: acceptance, damping
    solve.py       the one solve entry                       solve(model, data, params, scratch)
    solve_tiled.py its tile-block implementation (GPUs)

Arrays are persons first (``[person_capacity, ...]``); inactive slots (``inputs.active[p] == 0``) are never
written. Kernel arguments: ``model`` is read, ``..._in`` is read, ``..._out`` is written. Nothing here imports the
``wtrack`` controller: the kernels know joints, keypoints and cameras, not people.
"""

from .energy import energy
from .fk import forward_kinematics
from .jacobian import residual_jacobian
from .projection import DEPTH_MIN, project_keypoints
from .solve import SolveScratch, choose_implementation, linearize, make_scratch, solve
from .types import Data, DofKind, Model, SolveParams, make_data, make_model

__all__ = [
    "DEPTH_MIN",
    "Data",
    "DofKind",
    "Model",
    "SolveParams",
    "SolveScratch",
    "choose_implementation",
    "energy",
    "forward_kinematics",
    "linearize",
    "make_data",
    "make_model",
    "make_scratch",
    "project_keypoints",
    "residual_jacobian",
    "solve",
]
