"""The ``wtrack`` command line: ``track``, ``demo``, ``models`` (and ``eval``, ``batch`` where installed).

Bad input gets a one-line error on stderr and exit code 2; nothing half-written is left under a final name.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from .errors import UsageError

if TYPE_CHECKING:
    import numpy as np

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130


def _warn(msg: str) -> None:
    print(f"wtrack: warning: {msg}", file=sys.stderr)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UsageError(f"--size must look like 1280x720, got {text!r}") from None
    if not (0 < w <= MAX_PIXEL and 0 < h <= MAX_PIXEL):
        raise UsageError(f"--size must be between 1x1 and {MAX_PIXEL:.0f}x{MAX_PIXEL:.0f} pixels, got {text!r}")
    return w, h


MAX_PIXEL = 1.0e5
"""Keypoint coordinates beyond this [px] are taken as garbage when guessing the frame size."""
STANDARD_SIZES = [(640, 480), (1280, 720), (1920, 1080), (2560, 1440), (3840, 2160)]


def _guess_size(seq) -> tuple[int, int]:
    """The smallest standard frame size holding every confident keypoint."""
    import numpy as np

    mx = np.zeros(2)
    for d in seq:
        if len(d):
            # Missing keypoints may be NaN; absurd coordinates (inf, 1e308) say nothing about the frame size.
            kp = np.asarray(d.keypoints, dtype=np.float64)
            ok = (d.confidence > 0) & np.all(np.isfinite(kp) & (np.abs(kp) < MAX_PIXEL), axis=-1)
            if ok.any():
                mx = np.maximum(mx, kp[ok].max(0))
    for w, h in STANDARD_SIZES:
        if mx[0] <= w and mx[1] <= h:
            return w, h
    return int(np.ceil(mx[0])), int(np.ceil(mx[1]))


def _check_options(args) -> None:
    """Refuse absurd option values before any work (argparse checks only their types)."""
    import math

    def bad(name, value, rule):
        raise UsageError(f"{name} {rule}, got {value}")

    if args.fps is not None and not (math.isfinite(args.fps) and args.fps > 0):
        bad("--fps", args.fps, "must be a finite frame rate > 0")
    if args.fov is not None and not (math.isfinite(args.fov) and 0 < args.fov < 180):
        bad("--fov", args.fov, "must be a horizontal field of view in (0, 180) degrees")
    if args.max_frames is not None and args.max_frames < 1:
        bad("--max-frames", args.max_frames, "must be >= 1")
    if args.height is not None:
        _parse_heights(args.height)  # a one-line error before any work
    if getattr(args, "camera_motion", "auto") == "rotating" and getattr(args, "keypoints", None):
        raise UsageError("--camera-motion rotating follows the video's background: it needs video, image or webcam "
                         "input, not keypoints")  # fmt: skip
    if getattr(args, "online_calibration", False) and getattr(args, "keypoints", None):
        raise UsageError("--online-calibration is for video, image or webcam input: keypoint input is always "
                         "calibrated from all its frames")  # fmt: skip


def _selection(args) -> tuple[set[int] | None, tuple[int | None, int | None] | None]:
    """--ids and --frames as (ids, (first, end)), validated."""
    ids = None
    if args.ids is not None:
        try:
            ids = {int(x) for x in args.ids.split(",") if x.strip()}
        except ValueError:
            raise UsageError(f"--ids {args.ids}: expected track ids separated by commas, e.g. 0,3") from None
        if not ids or min(ids) < 0:
            raise UsageError(f"--ids {args.ids}: expected track ids >= 0 separated by commas, e.g. 0,3")
    frames = None
    if args.frames is not None:
        a, sep, b = args.frames.partition(":")
        try:
            lo = int(a) if a.strip() else None
            hi = int(b) if b.strip() else None
        except ValueError:
            lo = hi = -1
        if not sep or (lo is not None and lo < 0) or (hi is not None and hi < 0) or (
                lo is not None and hi is not None and hi <= lo):  # fmt: skip
            raise UsageError(f"--frames {args.frames}: expected FIRST:END input frame numbers (END excluded, "
                             "either may be left out), e.g. 100:400")  # fmt: skip
        frames = (lo, hi)
    if args.min_track_frames < 0:
        raise UsageError(f"--min-track-frames must be >= 0, got {args.min_track_frames}")
    return ids, frames


def _add_settings(p) -> None:
    """--preset, --set and --help-config: the tracker settings of ``track`` and ``batch``."""
    p.add_argument("--preset", choices=["default", "paper"], default="default", help="tracker settings")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="one tracker setting (repeatable), e.g. --set max_age=10 --set w_smooth=1; see --help-config",
    )
    p.add_argument("--help-config", action=_HelpConfig, help="list every tracker setting for --set, and exit")


def _add_selection(p) -> None:
    p.add_argument(
        "--min-track-frames",
        type=int,
        default=10,
        metavar="N",
        help="leave tracks fitted in fewer than N frames out of the exports (default 10; 0 keeps all)",
    )
    p.add_argument("--ids", metavar="I,J", help="export only these track ids (see a first run's summary)")
    p.add_argument("--frames", metavar="FIRST:END",
                   help="export only input frames FIRST <= n < END (either side may be omitted: 100:)")  # fmt: skip


def _parse_heights(text: str) -> tuple[float | None, str | None]:
    """--height: ``M`` (everyone), ``ID:M,ID:M`` (those track ids) or both (``1.70,3:1.85``) → (size, heights)."""
    everyone, per_id = None, []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        tid, sep, m = item.rpartition(":")
        try:
            value = float(m)
            if sep:
                int(tid)
        except ValueError:
            value = float("nan")
        if not (0.3 <= value <= 3.0) or (sep and (not tid.strip().isdigit())) or (not sep and everyone is not None):
            raise UsageError(f"--height {text}: expected a stature in metres (0.3-3.0) for everyone and/or ID:METRES "
                             "per track id, e.g. 1.70 or 0:1.62,3:1.85")  # fmt: skip
        if sep:
            per_id.append(f"{int(tid)}:{value}")
        else:
            everyone = value
    return everyone, ",".join(per_id) or None


def _config(args):
    """The tracker settings: the preset, then --height, then every --set key=value (validated)."""
    from .config import TrackerConfig, apply_settings

    cfg = TrackerConfig.paper() if args.preset == "paper" else TrackerConfig()
    if args.height is not None:
        everyone, per_id = _parse_heights(args.height)
        cfg = cfg.replace(size=everyone, heights=per_id)
    try:
        return apply_settings(cfg, args.set or [])
    except ValueError as e:
        raise UsageError(str(e)) from None


def _with_fps(cfg, args, fps: float):
    """The tracker settings at the input's frame rate (the output filter's time base), unless --set fps= gave one."""
    if any(item.partition("=")[0].strip() == "fps" for item in (args.set or [])):
        return cfg
    return cfg.replace(fps=float(fps))


class _HelpConfig(argparse.Action):
    """--help-config: every tracker setting with its type, default and meaning, then exit."""

    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        from .config import config_fields

        lines = ["tracker settings for --set KEY=VALUE (repeatable; after --preset and --height):", ""]
        lines += [f"  {name} ({kind}; default {default}): {doc}" for name, kind, default, doc in config_fields()]
        try:
            print("\n".join(lines))
        except BrokenPipeError:  # `| head`: the reader has gone, which is fine
            sys.stdout = None
        parser.exit()


def _camera(args, size: tuple[int, int]):
    from .camera import DEFAULT_FOV_DEG, Camera
    from .io.camera_files import load_camera

    if args.camera and args.fov is not None:
        raise UsageError("give --camera or --fov, not both")
    if args.camera:
        cam = load_camera(args.camera)
        if cam.width is None:
            cam.width, cam.height = size
        return cam
    fov = args.fov if args.fov is not None else DEFAULT_FOV_DEG
    cam = Camera.from_fov(size[0], size[1], fov)
    if args.fov is None:
        _warn(
            f"no camera given: assuming a {fov:.0f}° horizontal field of view (fx = fy = {cam.fx:.0f} px for "
            f"{size[0]}x{size[1]}) unless the people seen tell it; pass --camera camera.json or --fov DEG"
        )
    return cam


def _self_calibration(args, camera, cfg, layout: str, keypoints):
    """Decide what is estimated from the people seen: the floor when the camera has no extrinsics, the focal length
    too when only the image size is known. Keypoint input, and a recorded video detected first (``keypoints``: its
    detections), are calibrated from all their frames before tracking; a webcam, or a video with live outputs,
    online, by the tracker. Returns the camera and the config to track with."""
    from .calibration import calibrate
    from .roles import LayoutRoles

    focal_unknown = not args.camera and args.fov is None
    if camera.sources is None and not args.camera:
        how = "default field of view" if focal_unknown else "--fov"
        camera.sources = {"fx": how, "fy": how, "cx": "image centre", "cy": "image centre"}
    skeleton = _skeleton(args, layout, keypoints)
    roles = LayoutRoles.build(skeleton, layout)
    on = not camera.has_extrinsics and not args.no_calibration and len(roles.upright) >= 2
    if args.estimate_focal and not focal_unknown:
        raise UsageError("--estimate-focal is for input whose focal length is unknown: drop --fov or --camera")
    cfg = cfg.replace(self_calibrate=on, estimate_focal=on and args.estimate_focal)
    if not on or keypoints is None:
        return camera, cfg
    est = calibrate(keypoints, camera, roles, cfg.mean_size(skeleton), estimate_focal=cfg.estimate_focal,
                    keypoint_threshold=cfg.keypoint_threshold)  # fmt: skip
    if est is None:
        _warn("too few upright people to estimate the floor: world output is the camera frame")
        return camera, cfg.replace(self_calibrate=False)
    print(f"wtrack: floor estimated from the whole input: {est.summary()}", file=sys.stderr)
    return est.camera(camera), cfg.replace(self_calibrate=False)


def _skeleton(args, layout: str, keypoints):
    """The skeleton to track with, checked against the input's layout (one line naming both when they differ)."""
    from .skeleton import load_skeleton

    skeleton = load_skeleton(args.skeleton)
    where = args.skeleton or "the human skeleton"
    if layout not in skeleton.layouts:
        raise UsageError(f"{where}: has no keypoint layout '{layout}' (has: {', '.join(skeleton.layouts)})")
    count = keypoints.frames[0].keypoints.shape[1] if keypoints is not None and len(keypoints) else None
    if count is not None and count != len(skeleton.layouts[layout]):
        raise UsageError(f"{where}: layout '{layout}' has {len(skeleton.layouts[layout])} keypoints, "
                         f"{args.keypoints} has {count}")  # fmt: skip
    return skeleton


def _save_camera(camera, path: Path) -> None:
    import json

    from .export.common import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(camera.to_dict(), indent=1))


def _device(name: str) -> str:
    import warp as wp

    if name == "cuda":
        name = "cuda:0"
    try:
        wp.get_device(name)
    except Exception:
        known = ", ".join(d.alias for d in wp.get_devices())
        raise UsageError(f"--device {name}: Warp finds no such device (available: {known})") from None
    return name


def cmd_track(args) -> int:
    from .export.common import check_writable
    from .offline import OfflineSettings
    from .pipeline import Outputs, run
    from .tracker import Tracker

    if (args.input is None) == (args.keypoints is None):
        raise UsageError("give one input: a video, an image folder or a webcam index, or --keypoints PATH")
    outputs = Outputs(
        json=Path(args.out) if args.out else None,
        usd=Path(args.usd) if args.usd else None,
        gltf=Path(args.gltf) if args.gltf else None,
        fbx=Path(args.fbx) if args.fbx else None,
        bvh=Path(args.bvh) if args.bvh else None,
        preview=Path(args.preview) if args.preview else None,
        preview_style=args.preview_style,
        min_track_frames=args.min_track_frames,
    )
    outputs.ids, outputs.frames = _selection(args)
    streaming = args.serve is not None or args.vmc is not None
    if not any((outputs.json, outputs.usd, outputs.gltf, outputs.fbx, outputs.bvh, outputs.preview)) and not streaming:
        outputs.json = Path("wtrack_result.json")
        _warn(f"no output given: writing {outputs.json} (see --out, --usd, --gltf, --bvh, --preview)")
    outputs.check()
    for p in (outputs.json, outputs.usd, outputs.gltf, outputs.preview, Path(args.save_camera) if args.save_camera
              else None):  # fmt: skip
        if p is not None:
            check_writable(p)
    _check_options(args)
    device = _device(args.device)
    cfg = _config(args)

    images = None
    use_pipeline = False
    source = None
    if args.keypoints:
        from .io.keypoints import open_keypoints

        seq = open_keypoints(args.keypoints)
        layout = args.layout or seq.layout
        if args.layout and args.layout != seq.layout:
            raise UsageError(f"--layout {args.layout}: the keypoint input is in layout '{seq.layout}'")
        size = _parse_size(args.size) if args.size else None
        if size is None:
            size = _guess_size(seq)
            if not args.camera:
                _warn(f"frame size unknown for keypoint input: assuming {size[0]}x{size[1]} (pass --size WxH)")
        fps = args.fps or seq.fps or 30.0
        if not (args.fps or seq.fps):
            _warn("frame rate unknown for keypoint input: assuming 30 fps (pass --fps)")
        total = len(seq)
        frames = ((d, None, None) for d in seq)
    else:
        from .io.detector import PoseDetector
        from .io.frames import FrameSource

        if not args.model:
            raise UsageError("video, image and webcam input need --model m.onnx (see: wtrack models)")
        detector = PoseDetector(args.model, device=args.device)
        source = FrameSource(args.input)
        size = (source.width, source.height)
        fps = args.fps or source.fps or 30.0
        if not (args.fps or source.fps):
            _warn("the input has no frame rate: assuming 30 fps (pass --fps)")
        layout = detector.layout
        total = source.count
        if args.max_frames:
            total = min(total, args.max_frames) if total else args.max_frames

        from .io.stages import pipelined, sequential

        # Pipelined stages pay when the detector leaves the CPU free (on the GPU: 1.53x on an H200) and not on
        # 2 cores, where the CPU detector already uses both (0.96-0.99x there): the default follows the detector.
        use_pipeline = args.pipeline if args.pipeline is not None else detector.on_gpu
        images = True
    camera = _camera(args, size)
    stopped_detecting, detected, t_detect = None, None, 0.0
    if images:
        recorded = _detect_first(args, camera, streaming)
        motion = None
        # auto: a recorded video, detected first, is followed while detecting and the rotation kept where the camera
        # turned (the street video: feet within 0.10 m of the floor 77% → 88%, the fits upright); a live source or a
        # given floor keep the still camera (the online floor gains nothing from it).
        if args.camera_motion == "rotating" or (args.camera_motion == "auto" and recorded):
            from .io.motion import CameraRotation

            motion = CameraRotation(camera)  # the intrinsics as given: the floor found later does not change them
        frames = (pipelined if use_pipeline else sequential)(source, detector, args.max_frames, motion=motion)
        if recorded:
            # A recorded video whose floor is to be found: every frame is detected first and the floor estimated
            # from all of them, as for keypoint input. Estimated online instead, the fits before the estimate
            # (the first seconds, sized as the population's mean, no floor) and under each earlier estimate are
            # exported in the final estimate's world frame, where their feet float and sink: on the street
            # video 51% of the exported tracked lower ankles within 0.10 m of the floor, against 77% so (88% with
            # the camera followed, above).
            t_detect = time.perf_counter()
            items, stopped_detecting = _detect_all(frames, total, not args.quiet)
            t_detect = time.perf_counter() - t_detect
            if motion is not None:
                _report_turn(items, keep=args.camera_motion == "rotating")
            if outputs.preview is not None:  # the preview draws on the frames: they are decoded again (1-3 ms each)
                source.close()
                source = FrameSource(args.input)
                frames = _replayed(items, source)
            else:
                frames = ((det, None, d_ms, dec) for det, d_ms, dec in items)
            from .io.keypoints import KeypointSequence

            detected = KeypointSequence([det for det, _, _ in items], layout, str(args.input), fps)
            total = len(detected)
    camera, cfg = _self_calibration(args, camera, cfg, layout, seq if args.keypoints else detected)
    cfg = _with_fps(cfg, args, fps)
    tracker = Tracker(camera, cfg, skeleton=args.skeleton, layout=layout, device=device)
    if images is None and outputs.preview is not None:
        outputs.preview_size = size
    streams = _streams(args, tracker, fps)
    try:
        summary, _ = run(tracker, frames, fps, outputs, total=total, progress=not args.quiet,
                         offline=OfflineSettings() if args.offline else None, streams=streams, spool=True)  # fmt: skip
    finally:
        if source is not None:
            source.close()
        for stream in streams:
            stream.close()
    summary.pipelined = bool(images and use_pipeline)
    if stopped_detecting:
        summary.interrupted, summary.signal = True, stopped_detecting
    if detected is not None and summary.fps:  # end to end: the detection pass before the tracking loop counts too
        summary.fps = summary.frames / (t_detect + summary.frames / summary.fps)
    for line in summary.lines():
        print(line)
    for line in _stream_lines(streams):
        print(line)
    if tracker.floor is not None:
        print(f"floor estimated online: {tracker.floor.summary()}")
    elif cfg.self_calibrate:
        _warn("too few upright people were seen to estimate the floor: world output is the camera frame")
    if args.save_camera:
        _save_camera(tracker.camera, Path(args.save_camera))
        print(f"wrote camera {args.save_camera}")
    if summary.interrupted:
        import signal

        signum = summary.signal or signal.SIGINT
        name = "the user" if signum == signal.SIGINT else signal.Signals(signum).name
        print(f"stopped by {name} after {summary.frames} frames; outputs hold those frames", file=sys.stderr)
        webcam = args.input is not None and str(args.input).isdigit()
        return 0 if webcam and signum == signal.SIGINT else 128 + int(signum)
    return 0


def _detect_first(args, camera, streaming: bool) -> bool:
    """Whether a video's frames are all detected before tracking, so that the floor is estimated from all of them:
    a recorded video (not a webcam) whose camera has no extrinsics and is to be self-calibrated, with nothing live
    (no --serve, --vmc); ``--online-calibration`` keeps the online estimate. A turning camera's frames are turned
    into the first frame's camera for the estimate (:meth:`wtrack.Camera.unrotate`); a preview decodes the frames
    again while tracking."""
    webcam = args.input is not None and str(args.input).isdigit()
    return not (webcam or streaming or camera.has_extrinsics or args.no_calibration or args.online_calibration)


def _replayed(items: list[tuple], source) -> Iterator[tuple]:
    """The detection pass's (detections, detection ms, decode ms) with each frame's image decoded again from
    ``source`` (a fresh :class:`wtrack.io.frames.FrameSource` of the same input): items for the tracking loop that
    can draw a preview."""
    frames = iter(source)
    for det, d_ms, dec in items:
        image = None
        for i, img in frames:
            if i >= det.index:
                image = img if i == det.index else None
                break
        yield det, image, d_ms, dec


AUTO_TURN_DEG = 1.0
"""``--camera-motion auto``: a recorded video whose camera turns by less than this from its first frame [deg] is
taken as still (its measured rotation, the features' noise, dropped)."""


def _report_turn(items: list[tuple], keep: bool) -> None:
    """After the detection pass of a followed camera: how far it turned; under ``auto`` (not ``keep``) a camera that
    turned less than ``AUTO_TURN_DEG`` is taken as still, its frames' rotations dropped."""
    turn = max((_angle_deg(det.rotation) for det, _, _ in items if det.rotation is not None), default=0.0)
    if keep or turn >= AUTO_TURN_DEG:
        print(f"wtrack: the camera turns by up to {turn:.1f}° over the input: followed from the background "
              f"(--camera-motion still to ignore it)", file=sys.stderr)  # fmt: skip
        return
    for det, _, _ in items:
        det.rotation = None


def _angle_deg(rotation: np.ndarray) -> float:
    """The angle [deg] of a rotation matrix [3, 3]."""
    import numpy as np

    return float(np.degrees(np.arccos(np.clip((np.trace(rotation) - 1.0) / 2.0, -1.0, 1.0))))


def _detect_all(frames, total: int | None, progress: bool) -> tuple[list[tuple], int | None]:
    """Every (detections, detection ms, decode ms) of ``frames``, with progress; Ctrl-C or SIGTERM ends the
    detection early (what was detected is tracked and written). Returns them and the signal that stopped it."""
    from .pipeline import Progress, Stop, StopSignals

    out, bar, stopped = [], Progress(total, label="detecting", enabled=progress), None
    try:
        with StopSignals():
            for item in frames:
                out.append((item[0], item[2], item[3] if len(item) > 3 else None))
                bar.update(len(out), len(item[0]))
    except Stop as e:
        stopped = e.signum
    except KeyboardInterrupt:
        import signal

        stopped = signal.SIGINT
    finally:
        bar.close()
    return out, stopped


def _streams(args, tracker, fps: float) -> list:
    """The live outputs asked for (--serve, --vmc), started; ValueError in one line when one cannot start."""
    from . import live

    streams = []
    try:
        if args.serve is not None:
            server = live.live_server(tracker.skeleton, tracker.camera, fps, args.serve,
                                      title=str(args.input or args.keypoints))  # fmt: skip
            streams.append(server)
            print(f"live viewer at {server.url} (open it in a browser)", file=sys.stderr)
        if args.vmc is not None:
            sender = live.vmc_sender(tracker.skeleton, fps, args.vmc, people=args.vmc_people)
            streams.append(sender)
            last = sender.port + sender.people - 1
            ports = str(sender.port) if sender.people == 1 else f"{sender.port}-{last}"
            print(f"VMC to {sender.host}:{ports} (one avatar per port)", file=sys.stderr)
    except BaseException:
        for stream in streams:
            stream.close()
        raise
    return streams


def _stream_lines(streams: list) -> list[str]:
    out = []
    for s in streams:
        kind, unit = s.label, s.unit
        lat = f", latency {statistics.median(s.latency_ms):.1f} ms median" if len(s.latency_ms) else ""
        out.append(f"{kind}: {s.sent} {unit} sent, {s.dropped} dropped{lat}")
    return out


def cmd_view(args) -> int:
    """Show a result JSON in the 3D web viewer: serve it on 127.0.0.1, or write one self-contained HTML file."""
    from .viewer import ViewerServer, browser_video, load_scene, page_html

    scene = load_scene(args.result)
    video = Path(args.video) if args.video else None
    if video is not None and not video.is_file():
        raise UsageError(f"--video {video}: no such file")
    if args.html:
        from .export.common import atomic_path, check_writable

        out = check_writable(Path(args.html))
        if video is not None:  # beside the page, as browsers play it (a copy only when they cannot play it)
            playable = browser_video(video, out.with_name(out.stem + "_video.webm"), progress=_converting(video))
            url = playable.resolve().as_uri() if playable == video else playable.name  # the copy is beside the page
        html = page_html(scene, video=url if video is not None else None)
        with atomic_path(out) as tmp:
            tmp.write_text(html)
        print(f"wrote {out} ({len(scene['tracks'])} tracks, {len(scene['frames'])} frames; open it in a browser)")
        return 0
    playable = browser_video(video, progress=_converting(video)) if video is not None else None
    try:
        server = ViewerServer(page_html(scene, video="/video" if video else None), video=playable, host=args.host,
                              port=args.port)  # fmt: skip
    except BaseException:
        if playable is not None and playable != video:
            playable.unlink(missing_ok=True)
        raise
    print(f"viewer at {server.url} ({len(scene['tracks'])} tracks, {len(scene['frames'])} frames); Ctrl-C stops")
    sys.stdout.flush()
    if not args.no_browser:
        import webbrowser

        with contextlib.suppress(Exception):
            webbrowser.open(server.url)
    import signal

    previous = signal.signal(signal.SIGTERM, signal.default_int_handler)  # SIGTERM stops it as Ctrl-C does
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        server.close()
        if playable is not None and playable != video:
            playable.unlink(missing_ok=True)  # the converted temporary copy
    return 0


def _converting(video: Path):
    """A progress callback that says, once, that the video is being converted for the browser."""
    said = []

    def progress(n: int) -> None:
        if not said:
            said.append(1)
            print(f"wtrack: converting {video} to WebM for the browser...", file=sys.stderr)

    return progress


def cmd_demo(args) -> int:
    import tempfile

    from .demo import run_demo

    if args.frames is not None and ":" not in args.frames and args.frames.strip().isdigit():
        raise UsageError(f"--frames {args.frames}: the scene's length is --length {args.frames}; --frames takes "
                         "FIRST:END, the input frames to export")  # fmt: skip
    if not 1 <= args.length <= 100_000:
        raise UsageError(f"--length must be 1 to 100000 frames, got {args.length}")
    ids, frames = _selection(args)
    out = Path(args.out_dir) if args.out_dir else Path(tempfile.mkdtemp(prefix="wtrack_demo_"))
    device = _device(args.device)
    res = run_demo(out, frames=args.length, device=device, preview=not args.no_preview, progress=not args.quiet,
                   ids=ids, export_frames=frames, min_track_frames=args.min_track_frames)  # fmt: skip
    for line in res["summary"].lines():
        print(line)
    print(
        f"accuracy vs ground truth ({res['persons']} people, {res['person_frames']} person-frames, 2 px noise, "
        f"5% dropouts):\n"
        f"  MPJPE {res['mpjpe_mm']:.0f} mm root-relative, PA-MPJPE {res['pa_mpjpe_mm']:.0f} mm, "
        f"root {res['root_mm']:.0f} mm ({res['root_pct_depth']:.1f}% of depth), height {res['height_mm']:.0f} mm\n"
        f"  coverage {res['coverage'] * 100:.1f}% of fully visible person-frames, {res['id_switches']} identity "
        f"switches, {res['tracks']} tracks for {res['persons']} people"
    )
    if res["pa_mpjpe_mm"] > res["mpjpe_mm"]:
        print("  (PA-MPJPE can exceed MPJPE: the Procrustes alignment minimises squared errors, not their mean)")
    print(f"demo took {res['seconds']:.1f} s")
    return 0


def cmd_batch(args) -> int:
    """Many keypoint inputs tracked side by side in one set of arrays; one result JSON per input."""
    from .batch import BatchTracker, slot_bound
    from .export import to_bvh, to_gltf, to_json, to_usd
    from .export.common import OutputSet, check_writable
    from .io.keypoints import open_keypoints
    from .record import Recording

    if args.ray is not None:
        return _batch_on_ray(args)
    if args.model:
        raise UsageError("--model is for video inputs, which batch takes with --ray only")
    seqs = [open_keypoints(p) for p in args.keypoints]
    layouts = {s.layout for s in seqs}
    if len(layouts) != 1:
        raise UsageError(f"all inputs of a batch need one keypoint layout, got {', '.join(sorted(layouts))}")
    out_dir = Path(args.out_dir)
    names = [Path(p).stem or Path(p).name for p in args.keypoints]
    if len(set(names)) != len(names):
        raise UsageError("two inputs share a name; their result files would collide")
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = [f for f in formats if f not in ("json", "usd", "gltf", "fbx", "bvh")]
    if unknown or not formats:
        raise UsageError(f"--formats {args.formats}: choose from json, usd, gltf, fbx, bvh (comma-separated)")
    if "fbx" in formats:
        from .export.fbx import NEEDS_BPY, fbx_available

        if not fbx_available():
            raise UsageError(f"--formats fbx: {NEEDS_BPY}")
    ids, selected_frames = _selection(args)
    for n in names:
        for f in formats:
            name = {"json": f"{n}.json", "usd": f"{n}.usda", "gltf": f"{n}.glb", "fbx": f"{n}.fbx",
                    "bvh": f"{n}_bvh"}[f]  # fmt: skip
            check_writable(out_dir / name, directory=f == "bvh")
    device = _device(args.device)
    cfg = _config(args)
    size = _parse_size(args.size) if args.size else _guess_size([d for s in seqs for d in s])
    camera = _camera(args, size)
    layout = layouts.pop()
    fps = args.fps or 30.0
    cfg = _with_fps(cfg, args, fps)
    t0 = time.perf_counter()
    cap = max(slot_bound(s.frames, cfg.max_age) for s in seqs)
    bt = BatchTracker(camera, len(seqs), cfg, capacity=cap, skeleton=args.skeleton, layout=layout, device=device)
    recs = [Recording(bt.trackers[0].skeleton, camera, fps, layout) for _ in seqs]
    frames = max(len(s) for s in seqs)
    person_frames = 0
    for f in range(frames):
        step = [s.frames[f] if f < len(s) else None for s in seqs]
        for i, states in enumerate(bt.step(step)):
            if states is not None:
                recs[i].add(step[i].index if step[i].index is not None else f, states)
                person_frames += len(states)
    dt = time.perf_counter() - t0
    written = 0
    for rec, n in zip(recs, names, strict=True):
        shown = rec.for_export(min(args.min_track_frames, len(rec.frame_indices))).select(ids, selected_frames)
        with OutputSet() as files:  # one input's files appear together or not at all
            if "json" in formats:
                to_json(shown, files.file(out_dir / f"{n}.json"))
            if "usd" in formats:
                to_usd(shown, files.file(out_dir / f"{n}.usda"))
            if "gltf" in formats:
                to_gltf(shown, files.file(out_dir / f"{n}.glb"))
            if "fbx" in formats:
                from .export.fbx import to_fbx

                to_fbx(shown, files.file(out_dir / f"{n}.fbx"))
            if "bvh" in formats:
                to_bvh(shown, files.folder(out_dir / f"{n}_bvh"))
            files.commit()
        written += len(formats)
    rate = person_frames / max(dt, 1e-9)
    print(f"{len(seqs)} sequences, {frames} frame steps, {person_frames} person-frames in {dt:.2f} s "
          f"({rate:,.0f} person-frames/s); wrote {written} outputs into {out_dir}")  # fmt: skip
    return 0


def _batch_on_ray(args) -> int:
    """``wtrack batch --ray [ADDRESS]``: one Ray task per input (keypoints or, with --model, videos)."""
    from . import raybatch

    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    unknown = [f for f in formats if f not in raybatch.EXTENSIONS]
    if unknown or not formats:
        raise UsageError(f"--formats {args.formats}: choose from json, usd, gltf, fbx, bvh (comma-separated)")
    names = [Path(p).stem or Path(p).name for p in args.keypoints]
    if len(set(names)) != len(names):
        raise UsageError("two inputs share a name; their result files would collide")
    for p in args.keypoints:
        if not Path(p).exists():
            raise UsageError(f"{p}: no such file or folder")
    if args.model and not Path(args.model).is_file():
        raise UsageError(f"--model {args.model}: no such file")
    common = []
    for flag, value in (("--camera", args.camera), ("--fov", args.fov), ("--size", args.size), ("--fps", args.fps),
                        ("--height", args.height), ("--device", args.device), ("--preset", args.preset),
                        ("--skeleton", args.skeleton), ("--min-track-frames", args.min_track_frames),
                        ("--ids", args.ids), ("--frames", args.frames)):  # fmt: skip
        if value is not None:
            common += [flag, str(value)]
    for item in args.set or []:
        common += ["--set", item]
    out_dir = Path(args.out_dir)
    address = None if args.ray == "local" else args.ray
    t = time.perf_counter()
    results = raybatch.run(list(args.keypoints), names, out_dir, formats, common, address=address,
                           model=args.model, gpu=str(args.device).startswith("cuda"),
                           progress=lambda line: print(line, flush=True))  # fmt: skip
    failed = [r for r in results if r.status == "failed"]
    counts = {k: sum(r.status == k for r in results) for k in ("done", "skipped", "failed")}
    print(f"{len(results)} inputs on Ray in {time.perf_counter() - t:.1f} s: {counts['done']} done, "
          f"{counts['skipped']} skipped (complete), {counts['failed']} failed; outputs in {out_dir}")  # fmt: skip
    for r in failed:
        print(f"wtrack: error: {r.name}: {r.message}", file=sys.stderr)
    return EXIT_BAD_INPUT if failed else 0


def cmd_models(args) -> int:
    from .models import MODELS_TEXT, cache_dir, download

    if args.action == "download":
        if not args.url or not args.sha256:
            raise UsageError("wtrack models download URL --sha256 HEX")
        p = download(args.url, args.sha256, name=args.name)
        print(p)
        return 0
    print(MODELS_TEXT, end="")
    print(f"cache: {cache_dir()}")
    return 0


def options_without_help(parser: argparse.ArgumentParser | None = None) -> list[str]:
    """The options of any command that --help would show without a description (none should be)."""
    parser = parser or build_parser()
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out += [f"{name} {'/'.join(a.option_strings) or a.dest}" for a in sub._actions
                        if not a.help and not isinstance(a, argparse._HelpAction)]  # fmt: skip
    return out


def _eval_scenes() -> list[str]:
    from .eval.runner import SCENES

    return list(SCENES)


def _eval_configs() -> list[str]:
    from .eval.runner import CONFIGS

    return list(CONFIGS)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wtrack", description="Multi-person 3D skeleton tracking from one camera.")
    sub = parser.add_subparsers(dest="command", required=True)

    t = sub.add_parser("track", help="track a video, image folder, webcam or keypoint file")
    t.add_argument("input", nargs="?", help="video file, image folder, or webcam index (0, 1, ...)")
    t.add_argument("--keypoints", metavar="PATH", help="OpenPose JSON folder, COCO results .json or wtrack .npz")
    t.add_argument("--model", metavar="M.onnx", help="ONNX pose model for video/image/webcam input")
    t.add_argument("--camera", metavar="CAM", help="camera.json or OpenCV calibration .yml")
    t.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view when there is no camera file")
    t.add_argument("--size", metavar="WxH", help="frame size of keypoint input (guessed when absent)")
    t.add_argument("--fps", type=float, metavar="F", help="frame rate (the video's, or 30)")
    t.add_argument("--height", metavar="M|ID:M,...",
                   help="known statures [m]: M for everyone, ID:M for a track id (ids from an earlier run), e.g. "
                   "1.70 or 0:1.62,3:1.85 (exported heights then match)")  # fmt: skip
    t.add_argument("--out", metavar="result.json", help="wtrack.tracks/1 JSON")
    t.add_argument("--usd", metavar="out.usda", help="USD (UsdSkel) animation, .usda or .usdc")
    t.add_argument("--gltf", metavar="out.glb", help="glTF 2.0 binary: a skinned skeleton per person, and the camera")
    t.add_argument("--fbx", metavar="out.fbx", help="FBX through Blender (needs bpy: pip install 'wtrack[blender]')")
    t.add_argument("--bvh", metavar="DIR", help="one BVH file per person into DIR")
    t.add_argument(
        "--preview",
        metavar="out.mp4",
        help="preview video of the reprojected skeletons (.mp4: H.264, browsers play it; .avi)",
    )
    t.add_argument("--preview-style", choices=["panel", "overlay"], default="panel",
                   help="panel: top and side views, ids and frame number beside the picture (default); overlay: the "
                   "picture with the skeletons only")  # fmt: skip
    t.add_argument("--device", default="cpu", help="cpu or cuda (Warp device for the solve)")
    _add_settings(t)
    t.add_argument("--skeleton", metavar="FILE", help="skeleton file (default: the human skeleton)")
    t.add_argument("--layout", metavar="NAME", help="keypoint layout of the input (read from the input)")
    t.add_argument("--max-frames", type=int, metavar="N", help="stop after N frames")
    t.add_argument("--pipeline", action=argparse.BooleanOptionalAction, default=None,
                   help="video input: decode and detect ahead in threads while fitting (default: when the detector "
                   "runs on the GPU; on a small CPU the detector already uses every core)")  # fmt: skip
    t.add_argument("--camera-motion", choices=["auto", "still", "rotating"], default="auto",
                   help="video input: rotating follows a camera that pans or tilts (handheld, a pan-tilt head) from "
                   "the background and keeps the world, the floor and the people still in it (6-10 ms a frame on a "
                   "small CPU); still: the camera does not turn; auto (default): a recorded video whose floor is "
                   f"estimated is followed and taken as still where it turns less than {AUTO_TURN_DEG:g}°, live "
                   "input is still")  # fmt: skip
    t.add_argument(
        "--offline",
        action="store_true",
        help="refine every track over the whole recording before exporting (smoother, one set of bone lengths "
        "per person; for recorded input, not live; the preview shows the online fit)",
    )
    t.add_argument(
        "--no-calibration",
        action="store_true",
        help="do not estimate the floor (and focal length) from the people seen",
    )
    t.add_argument(
        "--online-calibration",
        action="store_true",
        help="video file input: estimate the floor while tracking, as for a webcam, instead of detecting every "
        "frame first and estimating it from all of them (the default for a recorded video without live outputs)",
    )
    _add_selection(t)
    t.add_argument(
        "--estimate-focal",
        action="store_true",
        help="experimental: also estimate the focal length from the people seen (without --fov or --camera)",
    )
    t.add_argument(
        "--save-camera",
        metavar="CAM.json",
        help="write the camera used, with what was estimated, as a camera.json for later runs",
    )
    t.add_argument(
        "--serve",
        nargs="?",
        const="127.0.0.1:8765",
        metavar="[HOST:]PORT",
        help="serve the live 3D viewer while tracking (default 127.0.0.1:8765; needs wtrack[live])",
    )
    t.add_argument(
        "--vmc",
        nargs="?",
        const="127.0.0.1:39539",
        metavar="HOST:PORT",
        help="stream each person to a VMC receiver over OSC/UDP (VSeeFace, EVMC4U, Warudo; default "
        "127.0.0.1:39539; person slot k on PORT+k; needs wtrack[live])",
    )
    t.add_argument("--vmc-people", type=int, default=4, metavar="N",
                   help="with --vmc: at most N avatars, on ports PORT to PORT+N-1 (default 4)")  # fmt: skip
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=cmd_track)

    v = sub.add_parser("view", help="show a result JSON in the 3D web viewer (a local page, or one HTML file)")
    v.add_argument("result", help="a wtrack.tracks/1 result JSON (wtrack track --out) or wtrack's GLB (--gltf)")
    v.add_argument("--video", metavar="VIDEO", help="the source video, shown in a corner in step with the timeline")
    v.add_argument("--html", metavar="out.html", help="write one self-contained HTML file instead of serving")
    v.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1, this machine only)")
    v.add_argument("--port", type=int, default=8000, help="port to serve on (default 8000; 0 picks a free one)")
    v.add_argument("--no-browser", action="store_true", help="do not open a browser, only print the address")
    v.set_defaults(func=cmd_view)

    d = sub.add_parser("demo", help="track a generated multi-person scene (no data or model needed)")
    d.add_argument(
        "--out-dir", help="where demo.usda, demo.json and demo_preview.mp4 go (default: a new temporary folder)"
    )
    d.add_argument("--length", type=int, default=240, metavar="N",
                   help="length of the generated scene in frames (default 240, 8 s)")  # fmt: skip
    _add_selection(d)
    d.add_argument("--device", default="cpu", help="cpu or cuda (Warp device for the solve)")
    d.add_argument("--no-preview", action="store_true", help="skip the preview video")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=cmd_demo)

    b = sub.add_parser("batch", help="track many keypoint inputs side by side (one set of arrays, one launch)")
    b.add_argument("keypoints", nargs="+", help="OpenPose folders, COCO results .json or wtrack .npz files")
    b.add_argument("--out-dir", required=True, help="one <input name>.json per input goes here")
    b.add_argument("--camera", metavar="CAM", help="camera.json or OpenCV calibration .yml for every input")
    b.add_argument("--fov", type=float, metavar="DEG", help="horizontal field of view when there is no camera file")
    b.add_argument("--size", metavar="WxH", help="frame size of the inputs (guessed when absent)")
    b.add_argument("--fps", type=float, help="frame rate of the inputs (the input's, or 30)")
    b.add_argument(
        "--height",
        metavar="M|ID:M,...",
        help="known statures [m]: M for everyone, ID:M for a track id of each input, e.g. 1.70",
    )
    b.add_argument("--device", default="cpu", help="cpu or cuda (Warp device for the solve)")
    _add_settings(b)
    b.add_argument("--skeleton", metavar="FILE", help="skeleton file (default: the human skeleton)")
    b.add_argument(
        "--formats",
        default="json",
        metavar="json,usd,gltf,fbx,bvh",
        help="what to write per input: <name>.json, <name>.usda, <name>.glb, <name>.fbx (needs bpy), <name>_bvh/ "
        "(default json)",
    )
    _add_selection(b)
    b.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="one Ray task per input: a local cluster on this machine, or the one at ADDRESS (needs wtrack[ray]); "
        "inputs whose outputs are complete are skipped, a failing input does not stop the others",
    )
    b.add_argument("--model", metavar="ONNX", help="with --ray: the pose model for video inputs")
    b.set_defaults(func=cmd_batch)

    e = sub.add_parser("eval", help="accuracy on motion-capture scenes, configurations side by side")
    e.add_argument("--shared", default=str(Path(__file__).resolve().parents[1] / ".." / "shared"),
                   help="the shared/ folder holding data/mocap")  # fmt: skip
    e.add_argument("--out", default="eval_out", help="where eval.md and eval.json go")
    e.add_argument("--quick", action="store_true", help="2 scenes, 60 frames, realistic noise, 2 configurations")
    e.add_argument("--scenes", help="comma-separated: " + ",".join(_eval_scenes()))
    e.add_argument(
        "--noise",
        help="comma-separated: none,low,realistic,heavy,correlated (default low,realistic; "
        "correlated: realistic noise of which 60%% of the variance persists for about 0.5 s)",
    )
    e.add_argument("--configs", help="semicolon-separated configuration names: " + "; ".join(_eval_configs()))
    e.add_argument("--frames", type=int, help="frames per scene")
    e.add_argument("--seeds", type=int, default=1,
                   help="detector-noise realisations per scene and noise level, averaged (default 1; the hard "
                   "scenes' depth solutions flip with the noise, so one seed misleads by several mm)")  # fmt: skip
    e.add_argument(
        "--camera",
        metavar="full,intrinsics,size",
        help="what the tracker is told of each scene's camera (comma-separated; default full); without "
        "the extrinsics the floor is self-calibrated, without a focal length that too; intrinsics-scale and "
        "size-scale also tell the scene's mean stature (population_height: the scale one camera cannot see)",
    )
    e.add_argument(
        "--offline",
        action="store_true",
        help="also score each configuration's tracks refined offline (a row 'NAME, offline' beside each)",
    )
    e.add_argument("--quiet", action="store_true", help="no per-run lines, only the table")
    e.set_defaults(func=lambda a: __import__("wtrack.eval.runner", fromlist=["main"]).main(a))

    m = sub.add_parser("models", help="where compatible pose models come from; download one into the cache")
    m.add_argument(
        "action",
        nargs="?",
        choices=["list", "download"],
        default="list",
        help="list compatible models and their licences, or download one",
    )
    m.add_argument("url", nargs="?", help="with download: the model's URL (file:// works too)")
    m.add_argument("--sha256", help="with download: the file's SHA-256, checked before it is kept")
    m.add_argument("--name", help="with download: the file name in the cache")
    m.set_defaults(func=cmd_models)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("wtrack: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, OSError) as e:
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        print(f"wtrack: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    raise SystemExit(main())
