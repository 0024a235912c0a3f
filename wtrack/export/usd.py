"""USD (UsdSkel) export: one SkelRoot per track id with a Skeleton and a bound SkelAnimation, plus the camera.

Stage: ``upAxis = Z``, ``metersPerUnit = 1``, ``timeCodesPerSecond = framesPerSecond = fps``, time codes are the
input's frame numbers. World: the calibrated world (camera extrinsics) or, without them, a level camera at the
origin looking along +y. Joint frames are oriented so that each joint's local +Y points at its (first) child:
DCC tools that draw bones along +Y (Blender) put each bone's tip on the child joint.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..kernels import DofKind
from ..record import Recording, Track
from ..skeleton import Skeleton
from .common import atomic_path

FILM_WIDTH_MM = 36.0
"""Horizontal aperture of the exported camera (a 35 mm full-frame back); focal length follows from fx."""


def joint_paths(skel: Skeleton) -> list[str]:
    """UsdSkel joint paths (``pelvis/spine/chest``...), parents before children."""
    paths: list[str] = []
    for j, name in enumerate(skel.joint_names):
        par = skel.joint_parent[j]
        paths.append(name if par < 0 else f"{paths[par]}/{name}")
    return paths


def _rotation_y_to(d: np.ndarray) -> np.ndarray:
    """The smallest rotation taking +Y onto unit vector d (180° about X when d = −Y)."""
    y = np.array([0.0, 1.0, 0.0])
    d = d / np.linalg.norm(d)
    c = float(y @ d)
    if c > 1 - 1e-9:
        return np.eye(3)
    if c < -1 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])
    axis = np.cross(y, d)
    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.arccos(c)).as_matrix()


def bone_orientations(skel: Skeleton) -> np.ndarray:
    """Per joint, the constant rotation [J, 3, 3] (in the joint's body frame) whose +Y points at its first child.

    Leaf joints continue their own bone's direction.
    """
    J = skel.joint_count
    out = np.tile(np.eye(3), (J, 1, 1))
    first_child = {}
    for j in range(1, J):
        first_child.setdefault(int(skel.joint_parent[j]), j)
    for j in range(J):
        c = first_child.get(j)
        d = skel.bone_fraction[c] if c is not None else skel.bone_fraction[j]
        if np.linalg.norm(d) > 1e-9:
            out[j] = _rotation_y_to(d)
    return out


def _matrix(rot: np.ndarray, trans: np.ndarray):
    """Gf.Matrix4d (row-vector convention) of a column-vector rotation and a translation."""
    from pxr import Gf

    m = np.eye(4)
    m[:3, :3] = rot.T
    m[3, :3] = trans
    return Gf.Matrix4d(m.tolist())


def local_transforms(skel: Skeleton, world_rot: np.ndarray, world_pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parent-relative rotations [..., J, 3, 3] and translations [..., J, 3] from world joint transforms."""
    par = skel.joint_parent.copy()
    par[0] = 0
    prot = world_rot[..., par, :, :]
    ppos = world_pos[..., par, :]
    lrot = np.einsum("...jba,...jbc->...jac", prot, world_rot)
    ltr = np.einsum("...jba,...jb->...ja", prot, world_pos - ppos)
    lrot[..., 0, :, :] = world_rot[..., 0, :, :]
    ltr[..., 0, :] = world_pos[..., 0, :]
    return lrot, ltr


def _quats_wxyz(rot: np.ndarray) -> np.ndarray:
    """[..., 3, 3] rotations → [..., 4] quaternions (w, x, y, z), float32."""
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()  # x, y, z, w
    return np.concatenate([q[:, 3:], q[:, :3]], axis=1).reshape(rot.shape[:-2] + (4,)).astype(np.float32)


def _track_world(rec: Recording, track: Track, orient: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rot, pos = rec.world_joint_transforms(track)
    return np.einsum("fjab,jbc->fjac", rot, orient), pos


def _rest_world(
    skel: Skeleton, size: float, orient: np.ndarray, final_dof: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Rest pose (with the track's final segment scales) standing at the world origin (body up = +Z, facing −Y),
    oriented joint frames."""
    base = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # body (left, up, forward) → world (x, z, −y)
    scale = skel.dof_kind == DofKind.SCALE
    dof = np.where(scale, final_dof, 0.0)
    floor = -min(skel.rest_joint_positions()[:, 1].min(), skel.rest_site_positions()[:, 1].min())
    pos, rot = skel.forward_kinematics(dof, size, np.array([0.0, 0.0, 0.0, 1.0]))
    pos = pos @ base.T + np.array([0.0, 0.0, floor * size])
    rot = np.einsum("ab,jbc,jcd->jad", base, rot, orient)
    return rot, pos


def to_usd(recording: Recording, path: str | Path, *, camera: bool = True) -> Path:
    """Write ``recording`` to ``path`` (``.usda`` text or ``.usdc`` binary by extension), atomically.

    Per track: ``/World/Person_<id>`` (SkelRoot) holding ``Skeleton`` (joints, bind and rest transforms of the
    personalised skeleton) with its bound ``Animation`` (translations float3[], rotations quatf[], scales half3[],
    time-sampled at the frames where the track is alive; the SkelRoot is invisible outside them and while the track
    is lost, i.e. extrapolated without a detection). Plus
    ``/World/Camera`` matching the intrinsics and extrinsics (its transform time-sampled per frame for a turning
    camera: :attr:`Recording.rotations`).
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    p = Path(path)
    if p.suffix.lower() not in (".usda", ".usdc", ".usd"):
        raise ValueError(f"{p}: USD output needs a .usda, .usdc or .usd extension")
    skel = recording.skeleton
    first, last = recording.frame_range
    orient = bone_orientations(skel)
    paths = joint_paths(skel)
    with atomic_path(p) as tmp:
        stage = Usd.Stage.CreateNew(str(tmp))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetTimeCodesPerSecond(recording.fps)
        stage.SetFramesPerSecond(recording.fps)
        stage.SetStartTimeCode(first)
        stage.SetEndTimeCode(last)
        world = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(world.GetPrim())
        stage.GetRootLayer().customLayerData = {"generator": "wtrack", "wtrack:skeleton": skel.name}
        if camera:
            _write_camera(stage, recording)
        joints = Vt.TokenArray(paths)
        for track in sorted(recording.tracks.values(), key=lambda t: t.id):
            root = UsdSkel.Root.Define(stage, f"/World/Person_{track.id}")
            root.GetPrim().SetCustomDataByKey("wtrack:track_id", int(track.id))
            root.GetPrim().SetCustomDataByKey("wtrack:height_m", recording.stature(track))
            sk = UsdSkel.Skeleton.Define(stage, root.GetPath().AppendChild("Skeleton"))
            sk.CreateJointsAttr(joints)
            sk.CreateJointNamesAttr(Vt.TokenArray(list(skel.joint_names)))
            rest_rot, rest_pos = _rest_world(skel, track.size, orient, np.asarray(track.dof[-1]))
            sk.CreateBindTransformsAttr(
                Vt.Matrix4dArray([_matrix(r, t) for r, t in zip(rest_rot, rest_pos, strict=True)])
            )
            lr, lt = local_transforms(skel, rest_rot, rest_pos)
            sk.CreateRestTransformsAttr(Vt.Matrix4dArray([_matrix(r, t) for r, t in zip(lr, lt, strict=True)]))
            anim = UsdSkel.Animation.Define(stage, sk.GetPath().AppendChild("Animation"))
            anim.CreateJointsAttr(joints)
            frames = np.asarray(track.frames)
            wrot, wpos = _track_world(recording, track, orient)
            lrot, ltr = local_transforms(skel, wrot, wpos)
            quats = _quats_wxyz(lrot)
            t_attr = anim.CreateTranslationsAttr()
            r_attr = anim.CreateRotationsAttr()
            s_attr = anim.CreateScalesAttr()
            ones = Vt.Vec3hArray.FromNumpy(np.ones((skel.joint_count, 3), dtype=np.float16))
            ltr32 = ltr.astype(np.float32)
            for k, f in enumerate(frames):
                tc = Usd.TimeCode(float(f))
                t_attr.Set(Vt.Vec3fArray.FromNumpy(ltr32[k]), tc)
                r_attr.Set(Vt.QuatfArray([Gf.Quatf(*map(float, q)) for q in quats[k]]), tc)
                s_attr.Set(ones, tc)
            binding = UsdSkel.BindingAPI.Apply(sk.GetPrim())
            binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
            UsdSkel.BindingAPI.Apply(root.GetPrim()).CreateSkeletonRel().SetTargets([sk.GetPath()])
            vis = root.CreateVisibilityAttr()
            f0, f1 = int(frames[0]), int(frames[-1])
            if f0 > first:
                vis.Set(UsdGeom.Tokens.invisible, Usd.TimeCode(f0 - 1))
            # Visible while fitted, invisible while lost (extrapolated): no invented motion is shown.
            tracked = track.tracked
            for k, f in enumerate(frames):
                if k == 0 or tracked[k] != tracked[k - 1]:
                    token = UsdGeom.Tokens.inherited if tracked[k] else UsdGeom.Tokens.invisible
                    vis.Set(token, Usd.TimeCode(float(f)))
            if f1 < last:
                vis.Set(UsdGeom.Tokens.invisible, Usd.TimeCode(f1 + 1))
            root.GetPrim().CreateAttribute("wtrack:frameRange", Sdf.ValueTypeNames.Int2, custom=True).Set(
                Gf.Vec2i(f0, f1)
            )
        stage.GetRootLayer().Save()
        del stage
    return p


def _write_camera(stage, recording: Recording) -> None:
    from pxr import Gf, UsdGeom

    cam = recording.camera
    A, b = recording.stage_transform()
    width = cam.width or int(round(2 * cam.cx))
    height = cam.height or int(round(2 * cam.cy))
    k = FILM_WIDTH_MM / width
    focal = cam.fx * k
    h_ap = FILM_WIDTH_MM
    v_ap = focal * height / cam.fy
    prim = UsdGeom.Camera.Define(stage, "/World/Camera")
    prim.CreateProjectionAttr(UsdGeom.Tokens.perspective)
    prim.CreateFocalLengthAttr(float(focal))
    prim.CreateHorizontalApertureAttr(float(h_ap))
    prim.CreateVerticalApertureAttr(float(v_ap))
    prim.CreateHorizontalApertureOffsetAttr(float((width / 2 - cam.cx) * h_ap / width))
    prim.CreateVerticalApertureOffsetAttr(float((cam.cy - height / 2) * v_ap / height))
    prim.CreateClippingRangeAttr(Gf.Vec2f(0.05, 1000.0))
    # OpenCV camera (x right, y down, looking +z) → USD camera (x right, y up, looking −z).
    flip = np.diag([1.0, -1.0, -1.0])
    op = prim.AddTransformOp()
    op.Set(_matrix(A @ flip, b))
    if recording.rotations:
        from pxr import Usd

        # A turning camera: its orientation per frame (x_frame = R · x_camera, so camera → world is A · Rᵀ).
        lo, hi = recording.frame_range
        for f, R in sorted(recording.rotations.items()):
            if lo <= f <= hi:
                op.Set(_matrix(A @ R.T @ flip, b), Usd.TimeCode(float(f)))
    prim.GetPrim().SetCustomDataByKey("wtrack:image_size", Gf.Vec2i(width, height))
