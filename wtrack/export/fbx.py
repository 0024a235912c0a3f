"""FBX export through Blender: the recording written as USD, imported by Blender's USD importer and written out by
Blender's FBX exporter (one armature per person, the animation baked per frame, the camera).

Needs Blender's Python module (``pip install "wtrack[blender]"``: bpy 4.2–5.0, Python 3.11). Units: metres in the
file (FBX's unit scale 1.0 = 1 cm is Blender's "FBX units scale" option: ``apply_unit_scale`` keeps Blender's
metres), Y up and −Z forward as Unity, Unreal and Maya expect from Blender's FBX.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..files import quiet_fd
from ..record import Recording
from .common import atomic_path
from .usd import to_usd

NEEDS_BPY = (
    "FBX export needs Blender's Python module: pip install 'wtrack[blender]' (bpy 4.2-5.0, Python 3.11); "
    "or import the USD output into Blender and export FBX there"
)


def fbx_available() -> bool:
    """Whether Blender's Python module can be imported here."""
    try:
        import bpy  # noqa: F401
    except ImportError:
        return False
    return True


def to_fbx(recording: Recording, path: str | Path) -> Path:
    """Write ``recording`` as FBX at ``path`` (``.fbx``) through Blender, atomically.

    Raises:
        ValueError: ``path`` is not .fbx, or bpy is not installed (a one-line message saying how to get it).
    """
    p = Path(path)
    if p.suffix.lower() != ".fbx":
        raise ValueError(f"{p}: FBX output needs a .fbx extension")
    try:
        import bpy
    except ImportError:
        raise ValueError(f"{p}: {NEEDS_BPY}") from None
    first, last = recording.frame_range
    with tempfile.TemporaryDirectory(prefix="wtrack_fbx_") as tmp, quiet_fd(1):  # Blender's progress lines
        usd = to_usd(recording, Path(tmp) / "scene.usdc")
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.wm.usd_import(filepath=str(usd))
        scene = bpy.context.scene
        scene.frame_start, scene.frame_end = first, last
        scene.render.fps = max(1, round(recording.fps))
        scene.render.fps_base = scene.render.fps / recording.fps
        with atomic_path(p) as out:
            bpy.ops.export_scene.fbx(
                filepath=str(out),
                object_types={"ARMATURE", "CAMERA", "EMPTY"},
                add_leaf_bones=False,  # the skeleton's end sites are joints already
                bake_anim=True,
                bake_anim_use_all_actions=False,
                bake_anim_use_nla_strips=False,
                bake_anim_simplify_factor=0.0,  # every frame, as tracked
                apply_unit_scale=True,
                axis_forward="-Z",
                axis_up="Y",
            )
        bpy.ops.wm.read_factory_settings(use_empty=True)
    return p
