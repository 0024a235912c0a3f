"""wtrack's benchmarks (timings live here, never in tests). From the checkout's root:

    python -m benchmarks kernels [--device cpu|cuda] [--persons 1,8,64,1024]
    python -m benchmarks tracker [--device cpu|cuda] [--persons 1,4,8,16] [--frames 150]
    python -m benchmarks offline [--device cpu|cuda] [--persons 1,8] [--frames 150]
    python -m benchmarks export [--persons 8] [--frames 3000]
    python -m benchmarks solve-kernels [--device cuda] [--slots 32,65536]
    python -m benchmarks speed [--device cuda] [--slots 1024,65536]    (also: python -m benchmarks)
    python -m benchmarks soak [--frames 30000] [--persons 8] [--mode both|spool|memory]
    python -m benchmarks streaming [--persons 1,8]     (VMC and WebSocket cost per person, latency)
    python -m benchmarks video [--video V] [--model M.onnx] [--frames N]   (decode/detect/track pipelined vs not)
    python -m benchmarks calibration [--noise low,realistic,heavy] [--seeds 2] [--camera intrinsics|size] [--online]

Every figure printed names the device it ran on; the NumPy/PyTorch baseline runs in the same process.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import warp as wp

from .kernels import bench_kernels
from .solve import bench_batch_end_to_end, bench_batch_solve, bench_reference, bench_solve_kernels
from .tracker import bench_offline, bench_tracker


def bench_speed(device: str, slots: list[int]) -> None:
    """Online ms/frame, batch throughput, batch end to end and the NumPy/PyTorch ratio, on one device."""
    bench_tracker(device, [1, 8, 32], 120)
    bench_batch_solve(device, slots)
    bench_batch_end_to_end(device, 1024)
    bench_reference(device, 1024)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what")
    sp = sub.add_parser("speed", help="online ms/frame, batch throughput and the NumPy/PyTorch ratio")
    sp.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    sp.add_argument("--slots", default="1024,65536")
    k = sub.add_parser("kernels", help="FK + projection + Jacobian throughput")
    k.add_argument("--device", default="cpu")
    k.add_argument("--persons", default="1,8,64,1024")
    k.add_argument("--layout", default="body25")
    t = sub.add_parser("tracker", help="ms per Tracker.update() on synthetic scenes")
    t.add_argument("--device", default="cpu")
    t.add_argument("--persons", default="1,4,8,16")
    t.add_argument("--frames", type=int, default=150)
    of = sub.add_parser("offline", help="online vs offline ms per frame, and the learned prior's cost")
    of.add_argument("--device", default="cpu")
    of.add_argument("--persons", default="1,8")
    of.add_argument("--frames", type=int, default=150)
    pk = sub.add_parser("solve-kernels", help="ms per kernel of the tiled (GPU) solve")
    pk.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    pk.add_argument("--slots", default="32,65536")
    so = sub.add_parser("soak", help="RSS and ms/frame over a long run with recording, and the export's peak")
    so.add_argument("--frames", type=int, default=30000)
    so.add_argument("--persons", default="8")
    so.add_argument("--device", default="cpu")
    so.add_argument(
        "--mode",
        choices=["both", "spool", "memory"],
        default="both",
        help="the recording spooled to disk, in memory, or both (each in its own process)",
    )
    e = sub.add_parser("export", help="seconds to export USD/BVH/JSON")
    e.add_argument("--persons", default="8")
    e.add_argument("--frames", type=int, default=3000)
    st = sub.add_parser("streaming", help="live output's cost per frame and person (VMC, WebSocket), and latency")
    st.add_argument("--persons", default="1,8")
    st.add_argument("--frames", type=int, default=90)
    vi = sub.add_parser("video", help="end-to-end video: the stages pipelined against one after the other")
    vi.add_argument("--video")
    vi.add_argument("--model")
    vi.add_argument("--frames", type=int)
    vi.add_argument("--device", default="cpu", help="where the tracker runs")
    vi.add_argument("--detector-device", help="where the detector runs (cpu, cuda; default: --device)")
    ca = sub.add_parser("calibration", help="self-calibration alone on wtrack eval's scenes, against the truth")
    ca.add_argument("--shared", default=str(Path(__file__).resolve().parents[1].parent / "shared"))
    ca.add_argument("--noise", default="low,realistic,heavy")
    ca.add_argument("--seeds", type=int, default=2)
    ca.add_argument("--camera", default="intrinsics", choices=["intrinsics", "size"])
    ca.add_argument("--online", action="store_true", help="the tracker's online estimate, fed its own ids")
    args = parser.parse_args(argv)
    if args.what is None:
        args = parser.parse_args(["speed"] + (argv or []))
    wp.init()
    persons = [int(x) for x in str(getattr(args, "persons", "1")).split(",") if x]
    if args.what == "kernels":
        bench_kernels(args.device, persons, args.layout)
    elif args.what == "tracker":
        bench_tracker(args.device, persons, args.frames)
    elif args.what == "offline":
        bench_offline(args.device, persons, args.frames)
    elif args.what == "solve-kernels":
        bench_solve_kernels(args.device, [int(x) for x in args.slots.split(",")])
    elif args.what == "speed":
        bench_speed(args.device, [int(x) for x in args.slots.split(",")])
    elif args.what == "soak":
        from .soak import bench_soak

        bench_soak(args.frames, persons[0], args.device, args.mode)
    elif args.what == "streaming":
        from .streaming import bench_streaming  # needs the live extra

        bench_streaming(persons, args.frames)
    elif args.what == "video":
        from .video import bench_video

        bench_video(args.video, args.model, args.frames, args.device, args.detector_device)
    elif args.what == "calibration":
        from .calibration import bench_calibration

        bench_calibration(Path(args.shared), args.noise.split(","), args.seeds, args.camera, args.online)
    elif args.what == "export":
        from .export import bench_export  # needs usd-core, which a bare GPU machine may lack

        bench_export(persons[0], args.frames)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
