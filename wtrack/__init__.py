"""wtrack: real-time multi-person 3D skeleton tracking from one RGB camera."""

from .skeleton import Skeleton, load_skeleton

__all__ = ["Skeleton", "load_skeleton"]
__version__ = "0.1.0"
