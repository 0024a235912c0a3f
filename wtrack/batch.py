"""Batch mode: many keypoint sequences tracked side by side in one set of slot arrays.

Each sequence keeps its own controller (association, spawning, ids) over a slice of one Data; every frame runs the
prediction and the solve as one launch (one CUDA graph on GPU) over the slots of all sequences, which is how a GPU
is filled. Results equal tracking each sequence on its own: the kernels compute every slot independently.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import fields

import numpy as np
import warp as wp

from .camera import Camera
from .config import TrackerConfig
from .kernels import Data, forward_kinematics, project_keypoints
from .kernels.solve_tiled import prepare_tiled, solve_lm_tiled
from .slots import allocate
from .tracker import Tracker, pick_solver
from .types import Detections, PersonState


def slot_bound(frames: Sequence[Detections], max_age: int) -> int:
    """Person slots a sequence can need: tracks alive at once ≤ candidates of the last max_age + 1 frames."""
    counts = np.array([len(d) for d in frames] or [0])
    window = max_age + 1
    padded = np.concatenate([np.zeros(window - 1, int), counts])
    sums = np.convolve(padded, np.ones(window, int), mode="valid")
    return max(1, int(sums.max()))


class BatchTracker:
    """Side-by-side trackers over one shared set of arrays.

    Args:
        cameras: one camera per sequence (or one for all).
        sequences: number of sequences; capacity: person slots per sequence.
    """

    def __init__(
        self,
        cameras: Camera | Sequence[Camera],
        sequences: int,
        config: TrackerConfig | None = None,
        *,
        capacity: int = 16,
        skeleton=None,
        layout: str = "coco17",
        device: str | None = None,
    ) -> None:
        cams = [cameras] * sequences if isinstance(cameras, Camera) else list(cameras)
        if len(cams) != sequences:
            raise ValueError(f"{len(cams)} cameras for {sequences} sequences")
        first = Tracker(cams[0], config, skeleton=skeleton, layout=layout, device=device)
        self.model, self.device, self.config = first.model, first.device, first.config
        self.capacity = capacity
        self.data = allocate(self.model, sequences * capacity, device=self.device)
        self.trackers: list[Tracker] = []
        for i, cam in enumerate(cams):
            view = Data(**{f.name: getattr(self.data, f.name)[i * capacity : (i + 1) * capacity] for f in fields(Data)})
            self.trackers.append(
                Tracker(cam, config, skeleton=first.skeleton, layout=layout, device=self.device, _data=view)
            )
        self._solve = pick_solver(self.config, self.model, self.device)
        self._graphs: dict = {}

    def step(self, detections: Sequence[Detections | None]) -> list[list[PersonState] | None]:
        """One frame of every sequence (None for a sequence that has ended)."""
        if len(detections) != len(self.trackers):
            raise ValueError(f"{len(detections)} frames for {len(self.trackers)} sequences")
        running = [d is not None for d in detections]
        predict = False
        for t, d, on in zip(self.trackers, detections, running, strict=True):
            if on:
                predict |= t._begin(d)
            else:
                t.data.active.zero_()
        if predict:
            self._run("predict", self._predict)
        solve = False
        for t, on in zip(self.trackers, running, strict=True):
            if on:
                solve |= t._middle()
        if solve:
            self._run("solve", self._solve_all)
        return [t._end() if on else None for t, on in zip(self.trackers, running, strict=True)]

    def _predict(self) -> None:
        forward_kinematics(self.model, self.data, dof=self.data.dof_pred)
        project_keypoints(self.model, self.data)

    def _solve_all(self) -> None:
        self._solve(self.model, self.data, self.trackers[0].params)

    def _run(self, name: str, launches) -> None:
        if not self.device.is_cuda:
            launches()
            return
        if name not in self._graphs:
            if self._solve is solve_lm_tiled:
                prepare_tiled(self.model, self.data)  # no allocation may happen inside the capture
            with wp.ScopedCapture(device=self.device) as cap:
                launches()
            self._graphs[name] = cap.graph
        wp.capture_launch(self._graphs[name])

    @classmethod
    def run(
        cls,
        sequences: Sequence[Sequence[Detections]],
        cameras: Camera | Sequence[Camera],
        config: TrackerConfig | None = None,
        *,
        capacity: int | None = None,
        **kw,
    ) -> list[list[list[PersonState]]]:
        """Track whole sequences side by side; returns per sequence its per-frame states."""
        cfg = config or TrackerConfig()
        cap = capacity or max(slot_bound(seq, cfg.max_age) for seq in sequences)
        bt = cls(cameras, len(sequences), cfg, capacity=cap, **kw)
        out: list[list[list[PersonState]]] = [[] for _ in sequences]
        for f in range(max(len(s) for s in sequences)):
            frame = [s[f] if f < len(s) else None for s in sequences]
            for i, states in enumerate(bt.step(frame)):
                if states is not None:
                    out[i].append(states)
        return out
