"""The main job, shared by ``wtrack track`` and ``wtrack demo``: frames → detections → tracker → exports."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .export import PreviewWriter, check_writable, to_bvh, to_gltf, to_json, to_usd
from .export.common import OutputSet
from .offline import ObservationLog, OfflineSettings, progress_units, refine
from .record import Recording
from .spool import remove_stale_spools
from .tracker import Tracker
from .types import Detections


@dataclass
class Outputs:
    """Where results go; None skips that output."""

    json: Path | None = None
    usd: Path | None = None
    gltf: Path | None = None
    fbx: Path | None = None
    """FBX through Blender (needs bpy: :mod:`wtrack.export.fbx`)."""
    bvh: Path | None = None
    preview: Path | None = None
    preview_size: tuple[int, int] | None = None
    preview_style: str = "panel"
    """``panel`` (top and side views, legend and frame number beside the picture) or ``overlay`` (the picture)."""
    min_track_frames: int = 0
    """Tracks fitted in fewer frames are left out of every export (see :meth:`Recording.for_export`)."""
    ids: set[int] | None = None
    """Only these track ids in every output (the preview included); all when None."""
    frames: tuple[int | None, int | None] | None = None
    """Only input frames first ≤ n < end in every output; either side open when None."""

    def selects(self, frame: int) -> bool:
        """Whether input frame number ``frame`` is in the selected range."""
        lo, hi = self.frames if self.frames is not None else (None, None)
        return (lo is None or frame >= lo) and (hi is None or frame < hi)

    def folder(self) -> Path | None:
        """Where the outputs go (the first file output's folder), None when there is no file output."""
        for p in (self.json, self.usd, self.gltf, self.fbx, self.preview):
            if p is not None:
                return Path(p).resolve().parent
        return Path(self.bvh).resolve() if self.bvh is not None else None

    def check(self) -> None:
        """Refuse unwritable outputs before any work is done."""
        for p in (self.json, self.usd, self.gltf, self.fbx, self.preview):
            if p is not None:
                check_writable(p)
        if self.usd is not None and Path(self.usd).suffix.lower() not in (".usda", ".usdc", ".usd"):
            raise ValueError(f"{self.usd}: USD output needs a .usda, .usdc or .usd extension")
        if self.gltf is not None and Path(self.gltf).suffix.lower() != ".glb":
            raise ValueError(f"{self.gltf}: glTF output needs a .glb extension (binary glTF)")
        if self.fbx is not None:
            from .export.fbx import NEEDS_BPY, fbx_available

            if Path(self.fbx).suffix.lower() != ".fbx":
                raise ValueError(f"{self.fbx}: FBX output needs a .fbx extension")
            if not fbx_available():
                raise ValueError(f"--fbx {self.fbx}: {NEEDS_BPY}")
        if self.preview is not None and Path(self.preview).suffix.lower() not in (".mp4", ".avi"):
            raise ValueError(f"{self.preview}: preview output needs an .mp4 or .avi extension")
        if self.bvh is not None:
            check_writable(self.bvh, directory=True)


@dataclass
class Summary:
    """What a run did; ms figures are medians over frames."""

    frames: int = 0
    ids: list[int] = field(default_factory=list)
    max_persons: int = 0
    detect_ms: float | None = None
    fit_ms: float = 0.0
    written: list[str] = field(default_factory=list)
    interrupted: bool = False
    signal: int | None = None
    """The signal (SIGINT or SIGTERM) that stopped the run, if one did."""
    exported: int | None = None
    """Tracks in the exports (after the minimum track length), None before they are written."""
    offline_ms: float | None = None
    """Offline refinement time per frame [ms] (None when the run was online)."""
    decode_ms: float | None = None
    """Frame decoding [ms per frame, median] when the input was decoded here (video, images, webcam)."""
    output_ms: float = 0.0
    """Recording, preview and live outputs [ms per frame, median]."""
    fps: float | None = None
    """End-to-end frames per second of the tracking loop (frame in → outputs written), None before the first."""
    pipelined: bool = False
    """Whether decoding and detection ran in threads beside the fitting (:func:`wtrack.io.stages.pipelined`)."""

    def lines(self) -> list[str]:
        out = [
            f"frames: {self.frames}",
            f"persons: up to {self.max_persons} at once, {len(self.ids)} track ids"
            + (f" ({', '.join(map(str, self.ids[:20]))}{', ...' if len(self.ids) > 20 else ''})" if self.ids else ""),
        ]
        if self.exported is not None and self.exported != len(self.ids):
            out.append(f"exported: {self.exported} tracks ({len(self.ids) - self.exported} too short to export)")
        if self.detect_ms is not None:
            out.append(f"detection: {self.detect_ms:.1f} ms per frame")
        out.append(f"fitting: {self.fit_ms:.2f} ms per frame")
        if self.fps is not None:
            parts = [f"decode {self.decode_ms:.1f}"] if self.decode_ms is not None else []
            parts += [f"detection {self.detect_ms:.1f}"] if self.detect_ms is not None else []
            parts += [f"fitting {self.fit_ms:.1f}", f"outputs {self.output_ms:.1f}"]
            overlap = "; decode and detection run beside fitting" if self.pipelined else ""
            out.append(f"end to end: {self.fps:.1f} frames/s (ms per frame: {', '.join(parts)}{overlap})")
        if self.offline_ms is not None:
            out.append(f"offline refinement: {self.offline_ms:.2f} ms per frame")
        out += [f"wrote {w}" for w in self.written]
        return out


class Progress:
    """Progress on stderr: a tqdm bar (rate, ETA) on a terminal; elsewhere (a log, a pipe) one plain line every 10%
    (every 100 items when the total is unknown), so logs stay readable.

    Args:
        total: items expected (None when unknown: a webcam); label: what is being done; enabled: False prints
        nothing; unit: the items' name (plural).
    """

    def __init__(self, total: int | None, label: str = "tracking", enabled: bool = True, unit: str = "frames") -> None:
        self.total, self.label, self.enabled, self.unit = total, label, enabled, unit
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()
        self._last_decile = -1
        self._bar = None
        if enabled and self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=label, unit=" " + unit.rstrip("s"), file=sys.stderr,
                             dynamic_ncols=True, leave=True)  # fmt: skip

    def update(self, done: int, persons: int | None) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            if persons is not None:
                self._bar.set_postfix_str(f"{persons} persons", refresh=False)
            self._bar.update(done - self._bar.n)
            return
        elapsed = max(time.perf_counter() - self.t0, 1e-9)
        rate = done / elapsed
        who = f", {persons} persons" if persons is not None else ""
        speed = f", {rate:.1f} {self.unit}/s" if rate > 0 else ""
        if self.total:
            frac = min(done / self.total, 1.0)
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            eta = f", ETA {_clock((self.total - done) / rate)}" if 0 < done < self.total else ""
            text = f"{self.label} [{bar}] {done}/{self.total} {self.unit}{who}{speed}{eta}"
            decile = int(frac * 10)
        else:
            text = f"{self.label}: {done} {self.unit}{who}{speed}"
            decile = done // 100
        if decile != self._last_decile:
            self._last_decile = decile
            sys.stderr.write(text + "\n")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _clock(seconds: float) -> str:
    """``m:ss`` (or ``h:mm:ss``) of a duration [s]."""
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def kernels_cached(cache_dir: str | Path | None = None) -> bool:
    """Whether Warp's kernel cache holds compiled wtrack kernels (else the first frames wait for compilation)."""
    import warp as wp

    d = Path(cache_dir or wp.config.kernel_cache_dir or _default_kernel_cache())
    return d.is_dir() and any(p.name.startswith("wp_wtrack.kernels.") for p in d.iterdir())


def _default_kernel_cache() -> Path:
    import warp as wp

    wp.init()  # sets the default cache path
    return Path(wp.config.kernel_cache_dir)


class Stop(KeyboardInterrupt):
    """SIGINT or SIGTERM while tracking: stop reading frames, then write what was tracked."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class StopSignals:
    """While tracking: SIGINT and SIGTERM (``timeout``, ``docker stop``) stop the run by raising :class:`Stop` —
    at once while waiting for a frame or fitting it, after the recording step when they arrive inside
    :meth:`recording` (so a frame is recorded whole or not at all). Only in the main thread (elsewhere signals
    cannot be caught)."""

    def __init__(self) -> None:
        self._critical = False
        self._pending: int | None = None
        self._old: dict = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handler) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)

    def _handler(self, signum, _frame) -> None:
        if self._critical:
            self._pending = signum
        else:
            raise Stop(signum)

    @contextlib.contextmanager
    def recording(self):
        self._critical = True
        try:
            yield
        finally:
            self._critical = False
        if self._pending is not None:
            raise Stop(self._pending)


@contextlib.contextmanager
def deferred_signals(seen: list[int] | None = None):
    """While writing outputs: SIGINT and SIGTERM are recorded in ``seen`` but wait until the block ends, so a second
    Ctrl-C during the export does not leave half a set of outputs (SIGKILL still can)."""
    seen = [] if seen is None else seen
    if threading.current_thread() is not threading.main_thread():
        yield seen
        return

    def handler(signum, _frame):
        seen.append(signum)
        print(f"wtrack: {signal.Signals(signum).name}: finishing the outputs first", file=sys.stderr)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield seen
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run(
    tracker: Tracker,
    frames: Iterable[tuple[Detections, np.ndarray | None, float | None]],
    fps: float,
    outputs: Outputs,
    *,
    total: int | None = None,
    progress: bool = True,
    on_frame=None,
    offline: OfflineSettings | None = None,
    streams: list | None = None,
    spool: bool = False,
) -> tuple[Summary, Recording]:
    """Track every frame and write the outputs.

    Args:
        frames: yields (detections with ``index``, the BGR image or None, detection ms or None[, decode ms]).
        on_frame: optional callback(detections, states) per frame (the demo scores itself with it).
        offline: refine every track over the whole sequence before exporting (:mod:`wtrack.offline`); the
            preview, written while tracking, shows the online fit.
        streams: live outputs (:mod:`wtrack.live`), each with ``send(frame_index, states, camera, t_read)`` and
            ``close()``; fed every frame (the selected ids only) and closed at the end. ``t_read`` is when the frame
            was read, before detection.
        spool: record to a temporary file beside the outputs instead of memory (flat memory on long runs; the
            CLI does); the returned recording is then closed, its arrays gone.
    Returns:
        the summary and the recording. Ctrl-C or SIGTERM stops reading; what was tracked so far is still written,
        completely (signals during the writing wait for it); ``summary.signal`` tells which stopped the run.
    """
    outputs.check()
    folder = outputs.folder()
    if spool and folder is not None:
        folder.mkdir(parents=True, exist_ok=True)
        remove_stale_spools(folder)  # a killed run's (SIGKILL) leftovers
    rec = recorded = Recording.for_tracker(tracker, fps, spool=(folder or True) if spool else None)
    cam = tracker.camera
    preview = None
    if outputs.preview is not None:
        size = outputs.preview_size or (cam.width or 1280, cam.height or 720)
        preview = PreviewWriter(outputs.preview, rec, size, outputs.preview_style)
    summary = Summary()
    det_ms, fit_ms, dec_ms, out_ms = [], [], [], []
    if progress and not kernels_cached():
        print("wtrack: compiling the kernels (first run only; about a minute on a small CPU)...", file=sys.stderr)
    bar = Progress(total, enabled=progress)
    ids: set[int] = set()
    kept: list[tuple[int, list]] = []  # (frame number, states) for the offline refinement
    if offline is not None:
        tracker.observation_log = ObservationLog()
    try:
        try:
            with StopSignals() as stop:
                t_loop = time.perf_counter()
                for n, item in enumerate(_frames(frames)):
                    det, image, d_ms = item[:3]
                    if len(item) > 3 and item[3] is not None:
                        dec_ms.append(item[3])
                    t_read = time.time() - (d_ms or 0.0) / 1e3
                    t = time.perf_counter()
                    states = tracker.update(det)
                    t_fit = time.perf_counter()
                    fit_ms.append((t_fit - t) * 1e3)
                    if d_ms is not None:
                        det_ms.append(d_ms)
                    index = det.index if det.index is not None else n
                    with stop.recording():
                        rec.add(index, states)
                        if det.rotation is not None:
                            rec.rotations[index] = det.rotation
                        if offline is not None:
                            kept.append((index, states))
                        summary.frames = n + 1
                    if (preview is not None or streams) and outputs.selects(index):
                        visible = states if outputs.ids is None else [s for s in states if s.id in outputs.ids]
                        if preview is not None:
                            preview.write(image, visible, index, det.rotation)
                        for stream in streams or ():
                            stream.send(index, visible, tracker.camera, t_read)
                    if on_frame is not None:
                        on_frame(det, states)
                    ids.update(s.id for s in states)
                    summary.max_persons = max(summary.max_persons, sum(s.status.value != "lost" for s in states))
                    out_ms.append((time.perf_counter() - t_fit) * 1e3)
                    summary.fps = (n + 1) / max(time.perf_counter() - t_loop, 1e-9)
                    bar.update(n + 1, len(states))
        except KeyboardInterrupt as e:
            summary.interrupted = True
            summary.signal = e.signum if isinstance(e, Stop) else signal.SIGINT
        finally:
            bar.close()
            for stream in streams or ():
                stream.close()
        with deferred_signals() as late:
            summary.ids = sorted(ids)
            rec.camera = tracker.camera  # the final self-calibration, if any, for every frame (a still camera)
            summary.fit_ms = float(np.median(fit_ms)) if fit_ms else 0.0
            summary.detect_ms = float(np.median(det_ms)) if det_ms else None
            summary.decode_ms = float(np.median(dec_ms)) if dec_ms else None
            summary.output_ms = float(np.median(out_ms)) if out_ms else 0.0
            if preview is not None:
                preview.close()
                summary.written.append(f"preview {outputs.preview}")
                preview = None
            if offline is not None and kept:
                rec = _refined(tracker, rec, kept, offline, summary, progress)
            stats = {"summary": {"frames": summary.frames, "fit_ms": summary.fit_ms, "detect_ms": summary.detect_ms}}
            if summary.offline_ms is not None:
                stats["summary"]["offline_ms"] = summary.offline_ms
            # On an input shorter than the minimum, a track seen throughout (once confirmed) is kept.
            whole = max(summary.frames - (tracker.config.confirm_frames - 1), 1)
            shown = rec.for_export(min(outputs.min_track_frames, whole)).select(outputs.ids, outputs.frames)
            summary.exported = len(shown.tracks)
            with OutputSet() as files:  # all or nothing: renamed together once every export has succeeded
                if outputs.json is not None:
                    to_json(shown, files.file(outputs.json), extra=stats)
                if outputs.usd is not None:
                    to_usd(shown, files.file(outputs.usd))
                if outputs.gltf is not None:
                    to_gltf(shown, files.file(outputs.gltf))
                if outputs.fbx is not None:
                    from .export.fbx import to_fbx

                    to_fbx(shown, files.file(outputs.fbx))
                if outputs.bvh is not None:
                    paths = to_bvh(shown, files.folder(outputs.bvh))
                files.commit()
            if outputs.json is not None:
                summary.written.append(f"JSON {outputs.json}")
            if outputs.usd is not None:
                summary.written.append(f"USD {outputs.usd}")
            if outputs.gltf is not None:
                summary.written.append(f"glTF {outputs.gltf}")
            if outputs.fbx is not None:
                summary.written.append(f"FBX {outputs.fbx}")
            if outputs.bvh is not None:
                summary.written.append(f"BVH {outputs.bvh}/ ({len(paths)} files)")
        if late and not summary.interrupted:
            summary.interrupted, summary.signal = True, late[0]
    except BaseException:
        if preview is not None:
            preview.abort()
        raise
    finally:
        recorded.close()  # the spool file, if any (the offline refinement's recording is in memory)
    return summary, rec


def _refined(tracker: Tracker, rec: Recording, kept: list, settings: OfflineSettings, summary: Summary,
             progress: bool) -> Recording:  # fmt: skip
    """The recording rebuilt from the offline refinement of the kept per-frame states."""
    units = progress_units(settings, tracker.skeleton)
    bar = Progress(units, enabled=progress, label="refining offline", unit="passes")
    t = time.perf_counter()
    refined = refine(tracker, [st for _, st in kept], tracker.observation_log, settings,
                     progress=lambda done, total: bar.update(done, None))  # fmt: skip
    bar.close()
    summary.offline_ms = (time.perf_counter() - t) * 1e3 / len(kept)
    out = Recording(rec.skeleton, rec.camera, rec.fps, rec.layout)
    out.rotations = rec.rotations
    for index, states in zip((i for i, _ in kept), refined, strict=True):
        out.add(index, states)
    return out


def _frames(frames) -> Iterator:
    yield from frames
