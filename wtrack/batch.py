"""Batch mode: many keypoint sequences tracked side by side in one set of slot arrays.

Each sequence keeps its own controller (association, spawning, ids) over a slice of one Data; every frame runs the
prediction and the solve as one launch (one CUDA graph on GPU) over the slots of all sequences, which is how a GPU
is filled. Results equal tracking each sequence on its own: the kernels compute every slot independently.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .camera import Camera
from .config import TrackerConfig
from .kernels import make_data
from .launch import Launcher
from .tracker import Tracker
from .types import Detections, PersonState


def slot_bound(frames: Sequence[Detections], max_age: int) -> int:
    """Person slots a sequence can need: reported tracks at once ≤ candidates of the last max_age + 1 frames (dormant
    tracks give their slots up when a batch runs out, see :meth:`wtrack.Tracker.plan`)."""
    counts = np.array([len(d) for d in frames] or [0])
    window = max_age + 1
    padded = np.concatenate([np.zeros(window - 1, int), counts])
    sums = np.convolve(padded, np.ones(window, int), mode="valid")
    return max(1, int(sums.max()))


class BatchTracker:
    """Side-by-side trackers over one shared set of arrays, driven through the trackers' phase protocol.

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
        self.data = make_data(self.model, sequences * capacity, device=self.device)
        self.trackers = [
            Tracker(cam, config, skeleton=first.skeleton, layout=layout, device=self.device,
                    shared_data=self.data.view(i * capacity, (i + 1) * capacity))
            for i, cam in enumerate(cams)
        ]  # fmt: skip
        self.launcher = Launcher(self.model, self.data, first.params)

    def step(self, detections: Sequence[Detections | None]) -> list[list[PersonState] | None]:
        """One frame of every sequence (None for a sequence that has ended)."""
        if len(detections) != len(self.trackers):
            raise ValueError(f"{len(detections)} frames for {len(self.trackers)} sequences")
        frames = []
        for t, d in zip(self.trackers, detections, strict=True):
            frames.append(t.begin(d) if d is not None else None)
            if d is None:
                t.data.inputs.active.zero_()
        if any(f is not None and f.needs_prediction for f in frames):
            self.launcher.predict()
        solve = [t.plan(f) for t, f in zip(self.trackers, frames, strict=True) if f is not None]
        if any(solve):
            self.launcher.solve()
        return [t.finish(f) if f is not None else None for t, f in zip(self.trackers, frames, strict=True)]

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
        """Track whole sequences side by side; returns per sequence its per-frame states (the same as one by one)."""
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


def track_batch(sequences, cameras, config: TrackerConfig | None = None, **kw) -> list[list[list[PersonState]]]:
    """Track many keypoint sequences side by side in one set of arrays (see :class:`BatchTracker`).

    Returns, per sequence, the list of per-frame states; the same as tracking each sequence on its own.
    """
    return BatchTracker.run(sequences, cameras, config, **kw)
