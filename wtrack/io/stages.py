"""Decode → detect → track as overlapping stages: a thread decodes frames, another runs the pose detector (a third
follows a turning camera where asked), and the caller's thread tracks, with small queues between them. OpenCV's
decoder and onnxruntime release the interpreter lock, so decoding and detection of the next frames run while the
current one is fitted.

Frames come out in order; an error in a stage is raised in the caller's thread; closing the iterator (or Ctrl-C in
the caller) stops every thread.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator

DEPTH = 4
"""Frames each queue may hold: enough to smooth out uneven stage times, little memory (4 frames of 1080p ≈ 25 MB)."""

_END = object()


class _Failed:
    def __init__(self, error: BaseException) -> None:
        self.error = error


def _put(q: queue.Queue, item, stop: threading.Event) -> bool:
    """Put unless asked to stop (never blocks for good: the consumer may be gone)."""
    while not stop.is_set():
        try:
            q.put(item, timeout=0.1)
            return True
        except queue.Full:
            continue
    return False


def pipelined(source, detector, max_frames: int | None = None, depth: int = DEPTH, motion=None) -> Iterator[tuple]:
    """Yield (detections, image, detection ms, decode ms) per frame of ``source`` (a :class:`FrameSource`), decoding
    and detecting ahead of the caller in two threads. ``motion`` (a :class:`wtrack.io.motion.CameraRotation`), when
    given, sets each frame's camera rotation in a third thread, beside the detection of the next frames (its time
    counts as detection): on the GPU machine the corner tracking took 7 ms a frame of the detection thread's 19."""
    stop = threading.Event()
    decoded: queue.Queue = queue.Queue(maxsize=depth)
    detected: queue.Queue = queue.Queue(maxsize=depth)
    turned: queue.Queue = queue.Queue(maxsize=depth) if motion is not None else detected

    def decode() -> None:
        try:
            it = iter(source)
            while not stop.is_set():
                t = time.perf_counter()
                try:
                    i, img = next(it)
                except StopIteration:
                    break
                if max_frames and i >= max_frames:
                    break
                if not _put(decoded, (i, img, (time.perf_counter() - t) * 1e3), stop):
                    return
        except BaseException as e:  # noqa: BLE001 (handed to the caller's thread)
            _put(decoded, _Failed(e), stop)
            return
        _put(decoded, _END, stop)

    def stage(inq: queue.Queue, outq: queue.Queue, work) -> None:
        """Take items from ``inq``, pass ``work(item)`` to ``outq``; the end marker and failures pass through."""
        while not stop.is_set():
            try:
                item = inq.get(timeout=0.1)
            except queue.Empty:
                continue
            if item is _END or isinstance(item, _Failed):
                _put(outq, item, stop)
                return
            try:
                out = work(item)
            except BaseException as e:  # noqa: BLE001
                _put(outq, _Failed(e), stop)
                return
            if not _put(outq, out, stop):
                return

    def detect(item: tuple) -> tuple:
        i, img, dec_ms = item
        t = time.perf_counter()
        det = detector(img, index=i)
        return det, img, (time.perf_counter() - t) * 1e3, dec_ms

    def turn(item: tuple) -> tuple:
        det, img, det_ms, dec_ms = item
        t = time.perf_counter()
        det = motion(img, det)  # in frame order: this one thread follows the camera
        return det, img, det_ms + (time.perf_counter() - t) * 1e3, dec_ms

    threads = [
        threading.Thread(target=decode, name="wtrack-decode", daemon=True),
        threading.Thread(target=stage, args=(decoded, turned, detect), name="wtrack-detect", daemon=True),
    ]
    if motion is not None:
        threads.append(threading.Thread(target=stage, args=(turned, detected, turn), name="wtrack-motion",
                                        daemon=True))  # fmt: skip
    for th in threads:
        th.start()
    try:
        while True:
            try:
                item = detected.get(timeout=0.1)  # a timeout, so that Ctrl-C reaches this thread at once
            except queue.Empty:
                continue
            if item is _END:
                return
            if isinstance(item, _Failed):
                raise item.error
            yield item
    finally:
        stop.set()
        for th in threads:
            th.join(timeout=5)


def sequential(source, detector, max_frames: int | None = None, motion=None) -> Iterator[tuple]:
    """The same items as :func:`pipelined`, one stage after the other in the caller's thread (for comparison)."""
    it = iter(source)
    while True:
        t = time.perf_counter()
        try:
            i, img = next(it)
        except StopIteration:
            return
        if max_frames and i >= max_frames:
            return
        dec_ms = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        det = detector(img, index=i)
        if motion is not None:
            det = motion(img, det)
        yield det, img, (time.perf_counter() - t) * 1e3, dec_ms
