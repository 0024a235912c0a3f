"""wtrack: real-time multi-person 3D skeleton tracking from one RGB camera."""

import warp as _wp

# A library should not print Warp's banner and module-load lines; lower wp.config.log_level to see them.
_wp.config.log_level = max(_wp.config.log_level, _wp.LOG_WARNING)


def _init_warp_quietly() -> None:
    """Initialise Warp now; on a machine without an NVIDIA driver, without its C-level "Could not find or load the
    NVIDIA CUDA driver" line (expected there, and printed on every run). With a driver, nothing is hidden."""
    import ctypes.util
    import os

    from .files import quiet_fd

    if ctypes.util.find_library("cuda") is not None or not hasattr(os, "dup"):
        return
    with quiet_fd(2):
        _wp.init()


_init_warp_quietly()

from .batch import BatchTracker, track_batch  # noqa: E402
from .camera import Camera  # noqa: E402
from .config import Solver, TrackerConfig  # noqa: E402
from .skeleton import Skeleton, load_skeleton  # noqa: E402
from .tracker import Tracker  # noqa: E402
from .types import Detections, PersonState, TrackStatus  # noqa: E402

__all__ = [
    "BatchTracker",
    "Camera",
    "Detections",
    "PersonState",
    "Skeleton",
    "Solver",
    "TrackStatus",
    "Tracker",
    "TrackerConfig",
    "load_skeleton",
    "track_batch",
]
__version__ = "0.1.0"
