"""``wtrack demo``: a procedurally generated multi-person scene run through the real pipeline, scored against its
own ground truth. Needs no data or model: the people are made by wtrack's own motion generator."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .config import TrackerConfig
from .eval.metrics import SequenceScorer
from .pipeline import Outputs, run
from .synth import EVAL_JOINTS, PersonSpec, make_scene
from .tracker import Tracker

FPS = 30.0


def demo_people(frames: int) -> list[PersonSpec]:
    """Six people: two cross in front of the camera, one waves, one walks away, one enters late, one leaves."""
    return [
        PersonSpec(1.66, (-5.2, 5.0), (3.0, 5.6), motion="walk"),
        PersonSpec(1.84, (4.8, 6.2), (-3.5, 5.2), motion="walk", phase=1.0),
        PersonSpec(1.72, (0.3, 4.0), (0.3, 4.0), motion="wave", facing=-np.pi / 2, first=20),
        PersonSpec(1.58, (-1.2, 4.2), (0.8, 8.5), motion="walk", phase=2.0, last=int(frames * 0.8)),
        PersonSpec(1.78, (-4.8, 7.0), (1.2, 7.5), motion="walk", phase=0.5, first=int(frames * 0.35)),
        PersonSpec(1.70, (1.8, 3.6), (1.8, 3.6), motion="stand", facing=-2.0, last=int(frames * 0.55)),
    ]


def run_demo(out_dir: str | Path, *, frames: int = 240, device: str | None = None, preview: bool = True,
             progress: bool = True, ids: set[int] | None = None, export_frames: tuple | None = None,
             min_track_frames: int = 10) -> dict:  # fmt: skip
    """Write ``demo.usda``, ``demo.json`` and ``demo_preview.mp4`` into ``out_dir``; return the accuracy (of every
    track: ``ids``, ``export_frames`` = (first, end) and ``min_track_frames`` choose what the files hold, as for
    ``wtrack track``)."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    scene = make_scene(demo_people(frames), frames, layout="body25", fps=FPS, noise_px=2.0, dropout=0.05, seed=7)
    tracker = Tracker(scene.camera, TrackerConfig(), layout="body25", device=device)
    skel = scene.skeleton
    scorer = SequenceScorer(
        joints=[skel.joint_index(n) for n in EVAL_JOINTS],
        bones=[(int(skel.joint_parent[j]), j) for j in (skel.joint_index(n) for n in EVAL_JOINTS) if j > 0],
        sizes={i: p.size for i, p in enumerate(scene.persons)},
    )
    frame_no = iter(range(frames))

    def score(det, states):
        f = next(frame_no)
        scorer.add(f, scene.truth_joints[f], scene.truth_ids[f], scene.fully_visible[f], states)

    outputs = Outputs(
        json=out / "demo.json",
        usd=out / "demo.usda",
        preview=out / "demo_preview.mp4" if preview else None,
        min_track_frames=min_track_frames,
        ids=ids,
        frames=export_frames,
    )
    summary, _ = run(
        tracker,
        ((d, None, None) for d in scene.frames),
        FPS,
        outputs,
        total=frames,
        progress=progress,
        on_frame=score,
    )
    result = scorer.summary()
    result["seconds"] = time.perf_counter() - t0
    result["summary"] = summary
    return result
