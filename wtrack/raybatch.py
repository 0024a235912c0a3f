"""``wtrack batch --ray``: many inputs (keypoint files or videos) on a Ray cluster, one task per input.

Each task runs ``wtrack track`` on its input inside a Ray worker (the same code path as on one machine: outputs
written all together or not at all), with a GPU when the solve runs on ``cuda``. A rerun skips the inputs whose
outputs all exist (they are only ever written complete); a failing input is reported with its one-line error and
does not stop the others; progress is printed as inputs done / total. Without ``--ray`` nothing of this is used
(``wtrack batch`` tracks keypoint inputs side by side in one process).

Ray is an optional extra (``pip install "wtrack[ray]"``): ``--ray`` starts a local cluster on this machine's cores,
``--ray ADDRESS`` joins an existing one (``ray://host:10001`` or ``host:6379``). On a cluster of several machines,
each needs wtrack installed, and the inputs, the model and the output folder must be reachable at the same paths
from every worker (a shared file system): tasks read and write files, nothing is shipped through Ray.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import UsageError

VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg", ".wmv"}
NEEDS_RAY = 'Ray is not installed: pip install "wtrack[ray]" (or pip install ray)'

EXTENSIONS = {"json": ".json", "usd": ".usda", "gltf": ".glb", "fbx": ".fbx", "bvh": "_bvh"}
TRACK_FLAGS = {"json": "--out", "usd": "--usd", "gltf": "--gltf", "fbx": "--fbx", "bvh": "--bvh"}


@dataclass
class Outcome:
    """What became of one input: ``status`` is ``done``, ``skipped`` (outputs already complete) or ``failed``."""

    name: str
    status: str
    message: str = ""
    seconds: float = 0.0


def outputs(out_dir: Path, name: str, formats: list[str]) -> list[Path]:
    """The files (a folder for BVH) that ``formats`` make of input ``name`` in ``out_dir``."""
    return [out_dir / f"{name}{EXTENSIONS[f]}" for f in formats]


def complete(out_dir: Path, name: str, formats: list[str]) -> bool:
    """Whether every output of ``name`` exists (exports are renamed into place together, so existing = complete)."""
    return all(p.exists() for p in outputs(out_dir, name, formats))


def track_argv(source: str, out_dir: Path, name: str, formats: list[str], common: list[str],
               model: str | None) -> list[str]:  # fmt: skip
    """``wtrack track`` arguments for one input: the video (with ``--model``) or ``--keypoints``, its outputs, and
    the options every input shares."""
    is_video = Path(source).suffix.lower() in VIDEO_SUFFIXES
    if is_video and model is None:
        raise UsageError(f"{source}: a video input needs --model (a pose model .onnx)")
    argv = ["track", source, "--model", model] if is_video else ["track", "--keypoints", source]
    for f, path in zip(formats, outputs(out_dir, name, formats), strict=True):
        argv += [TRACK_FLAGS[f], str(path)]
    return argv + common + ["--quiet"]


def run_one(argv: list[str]) -> tuple[int, str, float]:
    """Run ``wtrack track`` (in a Ray worker): (exit status, the last line it wrote to stderr, seconds)."""
    from .cli import main

    err = io.StringIO()
    t = time.perf_counter()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = main(argv)
    except Exception as e:  # noqa: BLE001 (reported per input, the others go on)
        rc, err = 1, io.StringIO(f"{type(e).__name__}: {e}")
    lines = [line for line in err.getvalue().splitlines() if line.strip()]
    last = lines[-1].removeprefix("wtrack: error: ") if lines else ""
    return int(rc), last, time.perf_counter() - t


def run(sources: list[str], names: list[str], out_dir: Path, formats: list[str], common: list[str], *,
        address: str | None, model: str | None, gpu: bool, progress=print) -> list[Outcome]:  # fmt: skip
    """Track ``sources`` on Ray, one task each (see the module docstring). Returns one Outcome per input, in order.

    Args:
        address: None for a local cluster on this machine, else the cluster's address.
        gpu: give each task one GPU (the solve runs on CUDA).
        progress: called with one line per finished input ("3/10 name: done in 4.2 s").
    """
    try:
        import ray
    except ImportError:
        raise UsageError(NEEDS_RAY) from None
    out_dir.mkdir(parents=True, exist_ok=True)
    argvs = {n: track_argv(s, out_dir, n, formats, common, model) for s, n in zip(sources, names, strict=True)}
    results: dict[str, Outcome] = {}
    todo = []
    for n in names:
        if complete(out_dir, n, formats):
            results[n] = Outcome(n, "skipped", "outputs already complete")
        else:
            todo.append(n)
    total, done = len(names), len(results)
    for n in names:
        if n in results:
            progress(f"{done}/{total} {n}: skipped (outputs already complete)")
    if not todo:
        return [results[n] for n in names]
    started = not ray.is_initialized()
    if started:
        with contextlib.redirect_stderr(io.StringIO()):
            ray.init(address=address, num_cpus=None if address else os.cpu_count(), include_dashboard=False,
                     log_to_driver=False, configure_logging=False)  # fmt: skip
    try:
        task = ray.remote(num_cpus=1, num_gpus=1 if gpu else 0, max_retries=0)(run_one)
        pending = {task.remote(argvs[n]): n for n in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            n = pending.pop(ref)
            try:
                rc, message, seconds = ray.get(ref)
            except Exception as e:  # noqa: BLE001 (a worker that died: this input failed, the others go on)
                rc, message, seconds = 1, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}", 0.0
            results[n] = Outcome(n, "done" if rc == 0 else "failed", message if rc else "", seconds)
            done += 1
            what = f"done in {seconds:.1f} s" if rc == 0 else f"failed: {message}"
            progress(f"{done}/{total} {n}: {what}")
    finally:
        if started:
            ray.shutdown()
    return [results[n] for n in names]
