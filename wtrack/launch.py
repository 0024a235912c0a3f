"""The per-frame launches over one set of slot arrays, and the host ↔ device copies around them.

:class:`Launcher` owns the solver scratch of its Data and runs the two launches of a frame — the prediction's FK
and projection, and the solve — replaying each as a CUDA graph on GPUs. A :class:`wtrack.Tracker` has one over its
own slots; a :class:`wtrack.batch.BatchTracker` has one over the slots of all its sequences.
"""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from .kernels import (
    Data,
    Model,
    SolveParams,
    choose_implementation,
    forward_kinematics,
    make_scratch,
    project_keypoints,
    solve,
)


class Launcher:
    """The launches of a frame over ``data``, with the solver scratch they need.

    Args:
        implementation: the solver implementation (``"thread"`` or ``"tiled"``); chosen from the device and the
            problem size when None.
        use_graphs: on CUDA, capture each launch sequence once and replay it (False: launch every time).
    """

    def __init__(
        self,
        model: Model,
        data: Data,
        params: SolveParams,
        *,
        implementation: str | None = None,
        use_graphs: bool = True,
    ) -> None:
        self.model, self.data, self.params = model, data, params
        self.device = wp.get_device(data.device)
        impl = implementation or choose_implementation(model, self.device, params)
        self.scratch = make_scratch(model, data.person_capacity, self.device, impl)
        self.use_graphs = use_graphs
        self._graphs: dict[str, wp.Graph] = {}

    @property
    def implementation(self) -> str:
        return self.scratch.implementation

    def predict(self) -> None:
        """FK and projection of every active slot at its prediction ``data.inputs.dof_pred``."""
        self._run("predict", self._predict)

    def solve(self) -> None:
        """The solve of every active slot (see :func:`wtrack.kernels.solve`)."""
        self._run("solve", self._solve)

    def forward(self) -> None:
        """FK alone of every active slot at ``data.inputs.dof_pred`` (the output filter's poses, after a solve)."""
        self._run("forward", self._forward)

    def _forward(self) -> None:
        forward_kinematics(self.model, self.data, dof=self.data.inputs.dof_pred)

    def _predict(self) -> None:
        forward_kinematics(self.model, self.data, dof=self.data.inputs.dof_pred)
        project_keypoints(self.model, self.data)

    def _solve(self) -> None:
        solve(self.model, self.data, self.params, self.scratch)

    def _run(self, name: str, launches) -> None:
        # Graphs hold array pointers: a Launcher is made anew whenever its Data is reallocated.
        if not (self.device.is_cuda and self.use_graphs):
            launches()
            return
        graph = self._graphs.get(name)
        if graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                launches()
            graph = self._graphs[name] = capture.graph
        wp.capture_launch(graph)


class Transfer:
    """Host ↔ device copies of per-frame arrays.

    On CUDA they go through reused pinned host buffers and asynchronous copies (no temporary allocation, one
    synchronisation per readback); ``WTRACK_PINNED=0`` uses plain ``assign()``/``numpy()`` (to benchmark both).
    """

    def __init__(self) -> None:
        self.pinned = os.environ.get("WTRACK_PINNED", "1") != "0"
        self._stages: dict[tuple[int, bool], wp.array] = {}

    def put(self, arr: wp.array, host: np.ndarray) -> None:
        """Upload ``host`` into ``arr``; on CUDA the staging buffer is not rewritten before the next readback."""
        if not (arr.device.is_cuda and self.pinned):
            arr.assign(host)
            return
        stage = self._stage(arr)
        stage.numpy()[...] = host.reshape(stage.numpy().shape)
        wp.copy(arr, stage)

    def get(self, *arrs: wp.array) -> list[np.ndarray]:
        """Download arrays (one synchronisation on CUDA)."""
        if not (arrs[0].device.is_cuda and self.pinned):
            return [a.numpy() for a in arrs]
        stages = [self._stage(a, read=True) for a in arrs]
        for st, a in zip(stages, arrs, strict=True):
            wp.copy(st, a)
        wp.synchronize_device(arrs[0].device)
        return [st.numpy().copy() for st in stages]

    def _stage(self, arr: wp.array, read: bool = False) -> wp.array:
        key = (id(arr), read)
        st = self._stages.get(key)
        if st is None or st.shape != arr.shape:
            st = self._stages[key] = wp.empty(arr.shape, dtype=arr.dtype, device="cpu", pinned=True)
        return st

    def clear(self) -> None:
        """Forget the staging buffers (after the arrays they stage were reallocated)."""
        self._stages.clear()
