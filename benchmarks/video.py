"""End-to-end video tracking: decode → detect → track one after the other against the pipelined stages
(:mod:`wtrack.io.stages`), same video, same model, same run, the USD export included; frames per second over the
whole run and each stage's ms per frame. Then the whole ``wtrack track`` command as a user runs it (a recorded
video: detected first, the camera followed, the floor from all frames) against ``--camera-motion still``.

python -m benchmarks video [--video V] [--model M.onnx] [--frames N] [--device D] [--detector-device D]
(defaults: the street video and YOLO11n-pose from ../shared, everything on the CPU)
"""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import time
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


def _one_run(video: Path, detector, make, frames: int | None, device: str, out: Path):
    """One end-to-end run; returns (summary, frames/s over the whole call: opening, tracking and the export to
    ``out``, USD or JSON)."""
    t = time.perf_counter()
    src = FrameSource(str(video))
    cam = Camera.from_fov(src.width, src.height, 60.0)
    tracker = Tracker(cam, TrackerConfig(), layout=detector.layout, device=device)
    try:
        outputs = Outputs(usd=out) if out.suffix == ".usdc" else Outputs(json=out)
        summary, _ = run(tracker, make(src, detector, frames), src.fps or 30.0, outputs, progress=False)
    finally:
        src.close()
    return summary, summary.frames / (time.perf_counter() - t)


def bench_video(video: str | None = None, model: str | None = None, frames: int | None = None,
                device: str = "cpu", detector_device: str | None = None, repeat: int = 2) -> dict:  # fmt: skip
    """The street video end to end, one stage after the other and pipelined, the USD written at the end, best of
    ``repeat``. The tracker runs on ``device``, the detector on ``detector_device`` (default: the same)."""
    video, model = Path(video or VIDEO), Path(model or MODEL)
    if not video.is_file() or not model.is_file():
        raise SystemExit(f"benchmarks video: needs {video} and {model} (the project's ../shared)")
    detector = PoseDetector(str(model), device=detector_device or device)
    on = "GPU (onnxruntime CUDA)" if detector.providers[0] == "CUDAExecutionProvider" else "CPU (onnxruntime)"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"# video: {video.name}, {model.name} on the {on}, {cores} CPU cores, tracking on {device_name(device)}, "
          f"USD export included, best of {repeat}")  # fmt: skip
    try:
        import pxr  # noqa: F401

        export = "out.usdc"
    except ImportError:  # a bare GPU machine may lack usd-core: the JSON export stands in (and says so)
        export = "out.json"
    print(f"#   exporting {export}")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / export
        _one_run(video, detector, sequential, 10, device, out)  # warm-up: kernels, the provider's first run
        rows, e2e = {}, {}
        for _ in range(repeat):
            for name, make in (("sequential", sequential), ("pipelined", pipelined)):
                summary, fps = _one_run(video, detector, make, frames, device, out)
                if name not in rows or fps > e2e[name]:
                    rows[name], e2e[name] = summary, fps
    for name, s in rows.items():
        dec = f"{s.decode_ms:.1f}" if s.decode_ms is not None else "-"
        print(f"{name:>10}: {e2e[name]:5.1f} frames/s end to end over {s.frames} frames ({s.fps:.1f} in the loop); "
              f"ms per frame: decode {dec}, detection {s.detect_ms:.1f}, fitting {s.fit_ms:.1f}, outputs "
              f"{s.output_ms:.1f}")  # fmt: skip
    print(f"pipelined / sequential: {e2e['pipelined'] / e2e['sequential']:.2f}x")
    # What a user's `wtrack track VIDEO --usd OUT` does by default on a recorded video: every frame detected first
    # (the handheld camera followed from the background), the floor estimated from all of them, then tracked;
    # against the camera taken as still, interleaved, best of ``repeat``.
    from wtrack.cli import main

    cli_fps: dict[str, float] = {}
    src = FrameSource(str(video))
    n = frames or src.count or 0
    src.close()
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeat):
            for motion in ("auto", "still"):
                target = Path(tmp) / export
                args = ["track", str(video), "--model", str(model), "--usd" if target.suffix == ".usdc" else "--out",
                        str(target), "--quiet", "--camera-motion", motion, "--device", device]  # fmt: skip
                if frames:
                    args += ["--max-frames", str(frames)]
                t = time.perf_counter()
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    rc = main(args)
                if rc == 0 and n:
                    cli_fps[motion] = max(cli_fps.get(motion, 0.0), n / (time.perf_counter() - t))
    for motion, fps in cli_fps.items():
        print(f"wtrack track, --camera-motion {motion:>5}: {fps:5.1f} frames/s end to end (the whole command)")
    if len(cli_fps) == 2:
        print(f"auto / still: {cli_fps['auto'] / cli_fps['still']:.2f}x")
    out = {k: {"fps": e2e[k], "loop_fps": v.fps, "decode_ms": v.decode_ms, "detect_ms": v.detect_ms,
               "fit_ms": v.fit_ms} for k, v in rows.items()}  # fmt: skip
    out.update({f"cli_{k}": {"fps": v} for k, v in cli_fps.items()})
    return out
