"""End-to-end video tracking: decode → detect → track one after the other against the pipelined stages
(:mod:`wtrack.io.stages`), same video, same model, same run; frames per second and each stage's ms per frame.

python -m benchmarks video [--video V] [--model M.onnx] [--frames N]   (defaults: the street video and YOLO11n-pose
from ../shared)
"""

from __future__ import annotations

import os
from pathlib import Path

from wtrack import Camera, Tracker, TrackerConfig
from wtrack.io.detector import PoseDetector
from wtrack.io.frames import FrameSource
from wtrack.io.stages import pipelined, sequential
from wtrack.pipeline import Outputs, run

from .common import device_name

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared"
VIDEO = SHARED / "data" / "video" / "openpose_example" / "video.avi"
MODEL = SHARED / "models" / "yolo11n_pose" / "yolo11n-pose.onnx"


def bench_video(video: str | None = None, model: str | None = None, frames: int | None = None,
                device: str = "cpu", repeat: int = 2) -> dict:  # fmt: skip
    video, model = Path(video or VIDEO), Path(model or MODEL)
    if not video.is_file() or not model.is_file():
        raise SystemExit(f"benchmarks video: needs {video} and {model} (the project's ../shared)")
    detector = PoseDetector(str(model), device="cpu")  # onnxruntime's CPU provider; the tracker on ``device``
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"# video: {video.name}, {model.name} on the CPU ({cores} cores), tracking on {device_name(device)}, "
        f"best of {repeat}"
    )
    rows = {}
    for _ in range(repeat):
        for name, make in (("sequential", sequential), ("pipelined", pipelined)):
            src = FrameSource(str(video))
            cam = Camera.from_fov(src.width, src.height, 60.0)
            tracker = Tracker(cam, TrackerConfig(), layout=detector.layout, device=device)
            try:
                summary, _ = run(tracker, make(src, detector, frames), src.fps or 30.0, Outputs(), progress=False)
            finally:
                src.close()
            if name not in rows or summary.fps > rows[name].fps:
                rows[name] = summary
    for name, s in rows.items():
        dec = f"{s.decode_ms:.1f}" if s.decode_ms is not None else "-"
        print(f"{name:>10}: {s.fps:5.1f} frames/s over {s.frames} frames; ms per frame: decode {dec}, detection "
              f"{s.detect_ms:.1f}, fitting {s.fit_ms:.1f}, outputs {s.output_ms:.1f}")  # fmt: skip
    print(f"pipelined / sequential: {rows['pipelined'].fps / rows['sequential'].fps:.2f}x")
    return {k: {"fps": v.fps, "decode_ms": v.decode_ms, "detect_ms": v.detect_ms, "fit_ms": v.fit_ms} for k, v in
            rows.items()}  # fmt: skip
