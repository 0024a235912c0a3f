"""Exports of tracked motion: USD (UsdSkel), glTF (GLB), BVH, the wtrack.tracks/1 JSON, and a preview video."""

from .bvh import to_bvh
from .common import OutputError, check_writable
from .gltf import to_gltf
from .json_io import read_json, to_json
from .preview import PreviewWriter, to_preview
from .usd import to_usd

__all__ = ["OutputError", "PreviewWriter", "check_writable", "read_json", "to_bvh", "to_gltf", "to_json", "to_preview",
           "to_usd"]  # fmt: skip
