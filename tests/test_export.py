"""Exports: USD (UsdSkel) read back through UsdSkel, the camera prim, BVH read back, JSON, preview, atomicity."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from wtrack import Tracker, TrackerConfig
from wtrack.export import OutputError, check_writable, read_json, to_bvh, to_json, to_preview, to_usd
from wtrack.record import Recording
from wtrack.synth import PersonSpec, make_scene

POS_TOL_M = 1e-3
PX_TOL = 0.5
FPS = 30.0


@pytest.fixture(scope="module")
def tracked():
    """A recording of two people; person B exists only in frames 10-40."""
    persons = [
        PersonSpec(1.68, (-2.0, 5.0), (2.0, 5.5), motion="walk"),
        PersonSpec(1.85, (1.0, 4.2), (1.0, 4.2), motion="wave", facing=-np.pi / 2, first=10, last=40),
    ]
    scene = make_scene(persons, 55, layout="body25", noise_px=1.0, seed=11)
    tr = Tracker(scene.camera, TrackerConfig(max_age=0), layout="body25")
    rec = Recording.for_tracker(tr, FPS)
    states_by_frame = {}
    for det in scene.frames:
        states = tr.update(det)
        rec.add(det.index, states)
        states_by_frame[det.index] = states
    assert len(rec.tracks) == 2
    return rec, states_by_frame


def _world_joints(rec, track):
    """Expected world joint positions [F, J, 3]: the track's joints (on its final skeleton) in the export world."""
    A, b = rec.stage_transform()
    joints, _ = rec.skeleton_pose(track)
    return joints @ A.T + b


def test_export_joints_are_the_tracked_joints(tracked):
    """The exported skeleton has the online pose: the root exactly and every bone's direction, with one set of bone
    lengths per track — the final size and segment scales, which online still settle (the size's median takes the
    upright frames' ground-plane estimates all along the track, and the segment lengths are an estimate over the
    frames as evidence accumulates: 4.5% apart just after the track's first frames, 0.5% at its end), so lengths
    agree to within 5% — the widths, whose frames count as a fifth of a frame's evidence (``width_evidence``) and so
    settle later, within 10% (8.3% measured) — and 1% over the track's last quarter (the widths 2.5%: 1.8%)."""
    rec, _ = tracked
    parent = rec.skeleton.joint_parent
    child = np.arange(len(parent))[parent >= 0]
    scale_dof = rec.skeleton.joint_scale_dof[child]
    width = (scale_dof >= 0) & rec.skeleton.dof_width[np.maximum(scale_dof, 0)]
    for track in rec.tracks.values():
        joints, _ = rec.skeleton_pose(track)
        online = np.asarray(track.joints_cam)
        np.testing.assert_allclose(joints[:, 0], online[:, 0], atol=1e-5)  # the root is never changed
        settled = np.asarray(track.frames) - track.frames[0] >= TrackerConfig().size_frames
        a = joints[settled][:, child] - joints[settled][:, parent[child]]
        b = online[settled][:, child] - online[settled][:, parent[child]]
        la, lb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
        cos = np.sum(a * b, axis=-1) / np.maximum(la * lb, 1e-12)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 0.1
        np.testing.assert_allclose(la[:, ~width], lb[:, ~width], rtol=0.05)
        np.testing.assert_allclose(la[:, width], lb[:, width], rtol=0.10)
        end = slice(-len(la) // 4, None)  # settled toward the end
        np.testing.assert_allclose(la[end][:, ~width], lb[end][:, ~width], rtol=0.01)
        np.testing.assert_allclose(la[end][:, width], lb[end][:, width], rtol=0.025)


def test_usd_joint_world_transforms_match_tracked_joints(tracked, tmp_path):
    """UsdSkel.Cache + SkeletonQuery.ComputeJointWorldTransforms give back the tracked joints (≤ 1 mm)."""
    from pxr import Usd, UsdSkel

    rec, _ = tracked
    path = to_usd(rec, tmp_path / "out.usda")
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    checked = 0
    for track in rec.tracks.values():
        root = UsdSkel.Root(stage.GetPrimAtPath(f"/World/Person_{track.id}"))
        cache.Populate(root, Usd.TraverseInstanceProxies())
        query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(f"/World/Person_{track.id}/Skeleton")))
        assert query  # a valid query is truthy
        want = _world_joints(rec, track)
        from pxr import UsdGeom

        xf_cache = UsdGeom.XformCache
        for k in np.linspace(0, len(track.frames) - 1, 5).astype(int):
            f = track.frames[k]
            mats = query.ComputeJointWorldTransforms(xf_cache(Usd.TimeCode(f)))
            got = np.array([[m[3][0], m[3][1], m[3][2]] for m in mats])
            np.testing.assert_allclose(got, want[k], atol=POS_TOL_M)
            checked += 1
    assert checked == 10
    assert stage.GetTimeCodesPerSecond() == FPS and stage.GetFramesPerSecond() == FPS
    from pxr import UsdGeom

    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, 54)


def test_usd_bone_tips_land_on_child_joints(tracked, tmp_path):
    """Each joint's local +Y (the bone axis DCC tools draw) points at its first child."""
    from pxr import Usd, UsdGeom, UsdSkel

    rec, _ = tracked
    stage = Usd.Stage.Open(str(to_usd(rec, tmp_path / "o.usdc")))
    track = next(iter(rec.tracks.values()))
    skel = rec.skeleton
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath(f"/World/Person_{track.id}")), Usd.TraverseInstanceProxies())
    q = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(f"/World/Person_{track.id}/Skeleton")))
    mats = np.array(q.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(track.frames[3]))))
    for j in range(1, skel.joint_count):
        par = skel.joint_parent[j]
        first_child = next(c for c in range(1, skel.joint_count) if skel.joint_parent[c] == par)
        if first_child != j:
            continue
        y_axis = mats[par][1, :3] / np.linalg.norm(mats[par][1, :3])
        d = mats[j][3, :3] - mats[par][3, :3]
        if np.linalg.norm(d) > 1e-6:
            assert np.dot(y_axis, d / np.linalg.norm(d)) > 0.999, skel.joint_names[par]


def test_usd_validation_reports_no_errors(tracked, tmp_path):
    """UsdValidation's registered validators report no errors on the exported stage."""
    from pxr import Usd, UsdValidation

    rec, _ = tracked
    stage = Usd.Stage.Open(str(to_usd(rec, tmp_path / "v.usda")))
    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadAllValidators()
    assert validators
    ctx = UsdValidation.ValidationContext(validators)
    errors = [e for e in ctx.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]
    assert not errors, [e.GetMessage() for e in errors]


def test_usd_camera_projects_like_the_tracker_camera(tracked, tmp_path):
    """A joint projected through the USD Camera prim lands on the tracker camera's pixel (≤ 0.5 px)."""
    from pxr import Gf, Usd, UsdGeom

    rec, _ = tracked
    stage = Usd.Stage.Open(str(to_usd(rec, tmp_path / "c.usda")))
    gcam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(Usd.TimeCode(0))
    frustum = gcam.frustum
    view, proj = frustum.ComputeViewMatrix(), frustum.ComputeProjectionMatrix()
    cam = rec.camera
    A, b = rec.stage_transform()
    track = next(iter(rec.tracks.values()))
    for x_cam in np.asarray(track.joints_cam[5])[::4]:
        x_w = A @ x_cam + b
        ndc = proj.Transform(view.Transform(Gf.Vec3d(*x_w)))
        u = (ndc[0] + 1) / 2 * cam.width
        v = (1 - ndc[1]) / 2 * cam.height
        want = cam.project(x_cam)
        assert abs(u - want[0]) <= PX_TOL and abs(v - want[1]) <= PX_TOL


def test_usd_samples_only_where_tracked(tracked, tmp_path):
    """A person present only in frames 10-40 has animation samples only there and is invisible outside."""
    from pxr import Usd, UsdGeom

    rec, _ = tracked
    stage = Usd.Stage.Open(str(to_usd(rec, tmp_path / "s.usda")))
    track = max(rec.tracks.values(), key=lambda t: t.frames[0])
    f0, f1 = track.frames[0], track.frames[-1]
    assert 10 <= f0 <= 13 and 40 <= f1 <= 41  # spawned within 3 frames, deleted at once (max_age = 0)
    anim = stage.GetPrimAtPath(f"/World/Person_{track.id}/Skeleton/Animation")
    for name in ("translations", "rotations", "scales"):
        times = anim.GetAttribute(name).GetTimeSamples()
        assert times == [float(f) for f in range(f0, f1 + 1)]
    vis = UsdGeom.Imageable(stage.GetPrimAtPath(f"/World/Person_{track.id}"))
    assert vis.ComputeVisibility(Usd.TimeCode(5)) == UsdGeom.Tokens.invisible
    assert vis.ComputeVisibility(Usd.TimeCode(f0 + 2)) == UsdGeom.Tokens.inherited
    assert vis.ComputeVisibility(Usd.TimeCode(50)) == UsdGeom.Tokens.invisible
    attr = anim.GetAttribute("rotations")
    assert str(attr.GetTypeName()) == "quatf[]"
    assert str(anim.GetAttribute("translations").GetTypeName()) == "float3[]"
    assert str(anim.GetAttribute("scales").GetTypeName()) == "half3[]"


def test_bvh_reproduces_joint_positions(tracked, tmp_path):
    """The BVH read back by the evaluation's BVH reader reproduces the tracked joints (≤ 1 mm) and the frame time."""
    from wtrack.eval.bvh import read_bvh

    rec, _ = tracked
    paths = to_bvh(rec, tmp_path / "bvh")
    assert len(paths) == 2
    skel = rec.skeleton
    for path in paths:
        track = rec.tracks[int(path.stem.split("_")[1])]
        bvh = read_bvh(path)
        pos = bvh.global_transforms()[0]
        assert bvh.frame_time == pytest.approx(1 / FPS)
        world = _world_joints(rec, track)
        bvh_world = pos / 100.0 @ np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # BVH (Y up, cm) → world
        # End Sites (no channels) are the leaf joints, in depth-first order of the hierarchy.
        kids = {
            j: [c for c in range(1, skel.joint_count) if skel.joint_parent[c] == j] for j in range(skel.joint_count)
        }
        dfs, stack = [], [0]
        while stack:
            j = stack.pop()
            dfs.append(j)
            stack.extend(reversed(kids[j]))
        leaves = iter([j for j in dfs if not kids[j]])
        mapping = [skel.joint_index(n) if ch else next(leaves) for n, ch in zip(bvh.names, bvh.channels, strict=True)]
        assert sorted(mapping) == list(range(skel.joint_count))
        for k, j in enumerate(mapping):
            np.testing.assert_allclose(bvh_world[:, k], world[:, j], atol=POS_TOL_M)
        assert pos.shape[0] == len(track.frames)


def test_json_contract(tracked, tmp_path):
    """The result JSON follows wtrack.tracks/1: fps, joint names, per-frame index and persons in metres."""
    rec, _ = tracked
    path = to_json(rec, tmp_path / "r.json")
    doc = read_json(path)
    assert doc["format"] == "wtrack.tracks/1" and doc["fps"] == FPS
    for name in ("pelvis", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle", "l_shoulder",
                 "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist", "neck", "head"):  # fmt: skip
        assert name in doc["joint_names"]
    assert [f["index"] for f in doc["frames"]] == list(range(55))
    person = doc["frames"][20]["persons"][0]
    track = rec.tracks[person["id"]]
    k = track.frames.index(20)
    np.testing.assert_allclose(person["joints_cam"], rec.skeleton_pose(track)[0][k], atol=1e-5)
    assert len(person["joints_cam"]) == len(doc["joint_names"])
    assert {"id", "status", "height", "confidence", "joints_cam", "joints_world", "keypoints_2d"} <= set(person)


def test_preview_video_has_every_frame(tracked, tmp_path):
    """The preview video holds one frame per input frame: the picture at the asked size, the panel beside it; .mp4
    is H.264 (what browsers play), .avi Motion JPEG; ``overlay`` is the picture alone."""
    import av
    import cv2

    from wtrack.export.preview import panel_width

    rec, states = tracked
    wide = 640 + panel_width(360)
    for name, style, codec, width in (("p.mp4", "panel", "h264", wide), ("o.mp4", "overlay", "h264", 640),
                                      ("p.avi", "panel", "mjpeg", wide)):  # fmt: skip
        path = to_preview(rec, states, tmp_path / name, size=(640, 360), style=style)
        with av.open(str(path)) as f:
            stream = f.streams.video[0]
            assert stream.codec_context.name == codec, (name, stream.codec_context.name)
            if codec == "h264":
                assert stream.codec_context.pix_fmt == "yuv420p"  # the profile browsers decode
        cap = cv2.VideoCapture(str(path))
        n = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            assert img.shape == (360, width, 3), (name, img.shape)
            n += 1
        assert n == 55, name


def test_preview_panel_never_covers_a_person(tracked, tmp_path):
    """Every person's projected skeleton lies in the picture; the panel (views, legend, frame number) is drawn
    beside it and leaves the picture exactly as the overlay style draws it; the legend shows each id's colour."""
    from wtrack.export.preview import PreviewWriter, colour

    rec, states = tracked
    panel = PreviewWriter(tmp_path / "p.mp4", rec, (640, 360), "panel")
    overlay = PreviewWriter(tmp_path / "o.mp4", rec, (640, 360), "overlay")
    x0, y0, x1, y1 = panel.picture
    try:
        for f in (0, 12, 30, 50):
            a, b = panel.render(None, states[f], f), overlay.render(None, states[f], f)
            assert np.array_equal(a[:, :x1], b), f"frame {f}: the panel changed the picture"
            assert a.shape[1] > x1 and (a[:, x1:] != a[0, -1]).any()  # the panel has content
            for s in states[f]:
                px = panel.project(s.joints_cam)
                inside = (px[:, 0] >= 0) & (px[:, 0] < 640) & (px[:, 1] >= 0) & (px[:, 1] < 360)
                assert np.all(px[inside, 0] < x1)  # every visible joint is in the picture, none under the panel
                legend = a[y1 - 120 :, x1:].reshape(-1, 3)
                assert (np.abs(legend.astype(int) - colour(s.id)).max(axis=1) == 0).sum() >= 50, (f, s.id)
    finally:
        panel.abort()
        overlay.abort()
    with pytest.raises(ValueError, match="--preview-style"):
        PreviewWriter(tmp_path / "x.mp4", rec, (640, 360), "inset")


def test_unwritable_paths_fail_clearly(tmp_path):
    """Unwritable outputs are refused up front with the path in the message."""
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        if not os.access(ro, os.W_OK):  # root may write read-only folders; the cases below still run
            with pytest.raises(OutputError, match="cannot write"):
                check_writable(ro / "out.usda")
    finally:
        os.chmod(ro, 0o700)
    with pytest.raises(OutputError, match="is a directory"):
        check_writable(tmp_path)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a directory"):
        check_writable(f, directory=True)
    with pytest.raises(OutputError, match="cannot write"):
        check_writable(f / "sub" / "x.json")


def test_interrupted_export_leaves_no_truncated_file(tracked, tmp_path, monkeypatch):
    """An export that fails midway leaves neither a partial file under the final name nor a temporary."""
    import wtrack.export.json_io as jio

    rec, _ = tracked
    target = tmp_path / "r.json"
    target.write_text('{"old": true}')

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(jio.json, "dumps", boom)
    with pytest.raises(KeyboardInterrupt):
        to_json(rec, target)
    assert json.loads(target.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]


def test_blender_imports_one_armature_per_person(tracked, tmp_path):
    """Blender (bpy, if installed) imports one armature per person with the right frame range and joints."""
    bpy = pytest.importorskip("bpy", reason="bpy not installed (pip install -e '.[blender]', Python 3.11)")
    rec, _ = tracked
    path = to_usd(rec, tmp_path / "b.usdc")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.usd_import(filepath=str(path))
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(arms) == len(rec.tracks)
    scene = bpy.context.scene
    assert (scene.frame_start, scene.frame_end) == rec.frame_range
    track = next(iter(rec.tracks.values()))
    f = track.frames[len(track.frames) // 2]
    scene.frame_set(f)
    arm = next(a for a in arms if a.parent is not None and a.parent.name == f"Person_{track.id}")
    want = _world_joints(rec, track)[track.frames.index(f)]
    checked = 0
    for j, name in enumerate(rec.skeleton.joint_names):
        pb = arm.pose.bones.get(name)
        if pb is not None:
            head = np.array(arm.matrix_world @ pb.head)
            np.testing.assert_allclose(head, want[j], atol=2e-3)
            children = [c for c in range(1, len(want)) if rec.skeleton.joint_parent[c] == j]
            if len(children) == 1:  # the bone's tip lands on its only child
                child = children[0]
                np.testing.assert_allclose(np.array(arm.matrix_world @ pb.tail), want[child], atol=2e-3)
                checked += 1
    assert checked >= 15


def test_fbx_reimported_by_blender_has_the_tracked_joints(tracked, tmp_path):
    """FBX (written by Blender from the USD) imported back into Blender: one armature per person, each joint
    within 1 mm of the tracked joint at three frames."""
    bpy = pytest.importorskip("bpy", reason="bpy not installed (pip install -e '.[blender]', Python 3.11)")
    from wtrack.export.fbx import to_fbx

    rec, _ = tracked
    path = to_fbx(rec.for_export(), tmp_path / "out.fbx")
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.fbx(filepath=str(path), axis_forward="-Z", axis_up="Y", use_anim=True, anim_offset=0.0)
    arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
    assert len(arms) == len(rec.tracks)
    scene = bpy.context.scene
    checked = 0
    for track in rec.tracks.values():
        arm = next(a for a in arms if any(f"Person_{track.id}" in n for n in (a.name, a.parent.name if a.parent
                                                                               else "")))  # fmt: skip
        want = _world_joints(rec, track)
        for k in (0, len(track.frames) // 2, len(track.frames) - 1):
            scene.frame_set(track.frames[k])
            for j, name in enumerate(rec.skeleton.joint_names):
                pb = arm.pose.bones.get(name)
                if pb is not None:
                    np.testing.assert_allclose(np.array(arm.matrix_world @ pb.head), want[k][j], atol=POS_TOL_M)
                    checked += 1
    assert checked >= 2 * 3 * 20


def test_fbx_without_blender_says_how(tracked, tmp_path, monkeypatch):
    import sys

    from wtrack.export.fbx import to_fbx

    monkeypatch.setitem(sys.modules, "bpy", None)
    with pytest.raises(ValueError, match=r"FBX export needs Blender's Python module: pip install 'wtrack\[blender\]'"):
        to_fbx(tracked[0], tmp_path / "out.fbx")
    assert not (tmp_path / "out.fbx").exists()


def _with_gaps(rec):
    """A copy of ``rec`` whose track 0 is lost (extrapolated) in frames 10-14 and from frame 45 on, plus a track 99
    fitted in only 4 frames."""
    import copy

    out = copy.deepcopy(rec)
    t = out.tracks[0]
    for k, f in enumerate(t.frames):
        if 10 <= f <= 14 or f >= 45:
            t.status[k] = "lost"
    short = copy.deepcopy(out.tracks[1])
    short.id = 99
    for name in ("frames", "dof", "joints_cam", "keypoints_2d", "status", "confidence"):
        setattr(short, name, getattr(short, name)[:4])
    out.tracks[99] = short
    return out


def test_exports_show_tracked_frames_only(tracked, tmp_path):
    """Exports hold each track over its tracked span: USD keys it invisible while lost, BVH covers the span only,
    JSON marks lost frames; tracks fitted in fewer than the minimum of frames are left out of all three."""
    from pxr import Usd, UsdGeom

    rec = _with_gaps(tracked[0]).for_export(min_track_frames=10)
    assert set(rec.tracks) == {0, 1}  # the 4-frame track is gone
    t = rec.tracks[0]
    first = tracked[0].tracks[0].frames[0]  # the first frames, while the track was tentative, are not reported
    assert first == TrackerConfig().confirm_frames - 1
    assert t.frames[0] == first and t.frames[-1] == 44  # the trailing lost frames are dropped
    to_usd(rec, tmp_path / "gaps.usda")
    stage = Usd.Stage.Open(str(tmp_path / "gaps.usda"))
    root = stage.GetPrimAtPath("/World/Person_0")
    vis = UsdGeom.Imageable(root)
    seen = {f: vis.ComputeVisibility(Usd.TimeCode(f)) for f in (5, 10, 14, 15, 44, 45, 50)}
    assert seen[5] == seen[15] == seen[44] == UsdGeom.Tokens.inherited
    assert seen[10] == seen[14] == seen[45] == seen[50] == UsdGeom.Tokens.invisible
    paths = to_bvh(rec, tmp_path / "bvh")
    assert sorted(p.name for p in paths) == ["person_0.bvh", "person_1.bvh"]
    frames = int(next(line for line in paths[0].read_text().splitlines() if line.startswith("Frames:")).split()[1])
    assert frames == 45 - first
    doc = json.loads(to_json(rec, tmp_path / "gaps.json").read_text())
    status = {f["index"]: [p["status"] for p in f["persons"] if p["id"] == 0] for f in doc["frames"]}
    assert status[12] == ["lost"] and status[20] != ["lost"] and status[50] == []
    assert all(p["id"] != 99 for f in doc["frames"] for p in f["persons"])


def test_cli_min_track_frames(tmp_path):
    """``--min-track-frames`` leaves short tracks out of the outputs (and is checked)."""
    from wtrack.cli import main
    from wtrack.io.keypoints import write_npz

    people = [PersonSpec(1.7, (-1.5, 5.0), (1.5, 5.0)), PersonSpec(1.7, (1.0, 6.0), (1.0, 6.0), motion="stand",
                                                                   facing=-np.pi / 2, first=20, last=25)]  # fmt: skip
    write_npz(tmp_path / "kp.npz", make_scene(people, 40, layout="body25", noise_px=1.0).frames, fps=30.0)
    ids = {}
    for n in (0, 10):
        out = tmp_path / f"r{n}.json"
        assert main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--size", "1280x720", "--min-track-frames",
                     str(n), "--out", str(out), "--quiet"]) == 0  # fmt: skip
        ids[n] = {t["id"] for t in json.loads(out.read_text())["tracks"]}
    assert len(ids[0]) == 2 and len(ids[10]) == 1  # the 6-frame person is left out
    assert main(["track", "--keypoints", str(tmp_path / "kp.npz"), "--min-track-frames", "-1", "--quiet"]) == 2


def test_bvh_keeps_time_across_a_dormant_gap(tracked, tmp_path):
    """A track unseen for a while (dormant, then recognised again) has no recorded frames there; its BVH still has
    one row per input frame of its span, holding the last pose, so the motion keeps its timing."""
    import copy

    rec = copy.deepcopy(tracked[0])
    t = rec.tracks[0]
    keep = [k for k, f in enumerate(t.frames) if not 20 <= f < 30]
    for name in ("frames", "dof", "joints_cam", "keypoints_2d", "status", "confidence"):
        setattr(t, name, [getattr(t, name)[k] for k in keep])
    (path,) = [p for p in to_bvh(rec, tmp_path / "bvh") if p.name == "person_0.bvh"]
    lines = path.read_text().splitlines()
    start = lines.index(next(line for line in lines if line.startswith("Frame Time:"))) + 1
    rows = [line.split() for line in lines[start:]]
    assert len(rows) == t.frames[-1] - t.frames[0] + 1
    assert rows[25 - t.frames[0]] == rows[19 - t.frames[0]]  # held through the gap


def test_outputs_are_written_as_one_set(tmp_path, monkeypatch):
    """A run whose USD export fails leaves the earlier JSON untouched and no temporaries; a reused BVH folder holds
    only the new run's person files afterwards."""
    import wtrack.pipeline as pipeline
    from wtrack.cli import main
    from wtrack.io.keypoints import write_npz

    write_npz(tmp_path / "kp.npz", make_scene([PersonSpec(1.7, (-1.5, 5.0), (1.5, 5.0))], 20, layout="body25",
                                              noise_px=1.0).frames, fps=30.0)  # fmt: skip
    out = tmp_path / "out"
    out.mkdir()
    (out / "r.json").write_text("earlier")
    (out / "bvh").mkdir()
    (out / "bvh" / "person_7.bvh").write_text("stale")
    (out / "bvh" / "notes.txt").write_text("kept")
    args = ["track", "--keypoints", str(tmp_path / "kp.npz"), "--out", str(out / "r.json"), "--usd",
            str(out / "r.usda"), "--bvh", str(out / "bvh"), "--quiet"]  # fmt: skip

    def broken(*a, **k):
        raise ValueError("usd writer failed")

    monkeypatch.setattr(pipeline, "to_usd", broken)
    assert main(args) == 2
    assert (out / "r.json").read_text() == "earlier" and not (out / "r.usda").exists()
    assert sorted(p.name for p in out.rglob("*")) == ["bvh", "notes.txt", "person_7.bvh", "r.json"]
    monkeypatch.undo()
    assert main(args) == 0
    assert json.loads((out / "r.json").read_text())["format"] == "wtrack.tracks/1"
    assert sorted(p.name for p in (out / "bvh").iterdir()) == ["index.json", "notes.txt", "person_0.bvh"]


def test_a_killed_runs_temporaries_are_cleaned_up(tmp_path):
    """Temporaries that a killed run (SIGKILL) left beside an output are removed by the next run writing it; fresh
    ones (another run still writing) are left alone."""
    import time

    from wtrack.export.common import STALE_SECONDS, OutputSet

    stale, fresh = tmp_path / ".r.abc123.json", tmp_path / ".r.def456.json"
    stale.write_text("half")
    fresh.write_text("half")
    old = time.time() - 2 * STALE_SECONDS
    os.utime(stale, (old, old))
    with OutputSet() as files:
        files.file(tmp_path / "r.json").write_text("{}")
        files.commit()
    assert not stale.exists() and fresh.exists() and (tmp_path / "r.json").read_text() == "{}"


GLTF_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # world Z up → glTF Y up, as FORMATS.md says


def test_gltf_joints_match_the_tracked_joints(tracked, tmp_path):
    """The GLB read back node by node: every joint's world position at every frame of each track within 1 mm of
    the tracked joints; a track is scaled to nothing (hidden) outside its frames; the camera node is the camera."""
    pytest.importorskip("pygltflib")
    from tests.gltf_tools import GLB
    from wtrack.export import to_gltf

    rec, _ = tracked
    shown = rec.for_export()
    path = to_gltf(shown, tmp_path / "out.glb")
    glb = GLB(path)
    first = shown.frame_range[0]
    names = rec.skeleton.joint_names
    for track in shown.tracks.values():
        want = _world_joints(shown, track)
        nodes = [glb.node_index(f"{track.id}:{n}") for n in names]
        for k in range(0, len(track.frames), 7):
            t = (track.frames[k] - first) / FPS
            got = np.stack([glb.world(n, t)[:3, 3] for n in nodes]) @ GLTF_FROM_WORLD  # back to the world
            np.testing.assert_allclose(got, want[k], atol=POS_TOL_M)
        scale = [glb.value(nodes[0], "scale", (f - first) / FPS)[0] for f in shown.frame_indices]
        present = dict(zip(track.frames, track.tracked, strict=True))
        assert scale == [1.0 if present.get(f, False) else 0.0 for f in shown.frame_indices]
    cam = glb.world(glb.node_index("Camera"), 0.0)
    centre = GLTF_FROM_WORLD.T @ cam[:3, 3]
    np.testing.assert_allclose(centre, rec.camera.center_world, atol=1e-6)
    forward = GLTF_FROM_WORLD.T @ -cam[:3, 2]  # a glTF camera looks along its −Z
    np.testing.assert_allclose(forward, rec.camera.R[2], atol=1e-6)


def test_gltf_passes_the_khronos_validator(tracked, tmp_path):
    pytest.importorskip("pygltflib")
    from tests.gltf_tools import validate, validator_dir
    from wtrack.export import to_gltf

    tool = validator_dir()
    if tool is None:
        pytest.skip("no Node/npm or the gltf-validator package could not be installed")
    rec, _ = tracked
    report = validate(to_gltf(rec.for_export(), tmp_path / "out.glb"), tool)
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"][:10]


def test_gltf_needs_a_glb_name(tracked, tmp_path):
    from wtrack.export import to_gltf

    with pytest.raises(ValueError, match="needs a .glb extension"):
        to_gltf(tracked[0], tmp_path / "out.gltf")


def test_cli_fbx_without_blender_is_refused_before_tracking(tmp_path, capsys):
    """Without bpy, --fbx is refused up front in one line (nothing tracked, nothing written)."""
    from wtrack.cli import main
    from wtrack.export.fbx import fbx_available
    from wtrack.io.keypoints import write_npz

    if fbx_available():
        pytest.skip("bpy is installed here: the refusal cannot be seen")
    scene = make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0))], 5, layout="body25")
    npz = write_npz(tmp_path / "kp.npz", scene.frames, fps=30.0)
    assert main(["track", "--keypoints", str(npz), "--size", "1280x720", "--fbx", str(tmp_path / "o.fbx"),
                 "--out", str(tmp_path / "r.json"), "--quiet"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--fbx" in err and "pip install 'wtrack[blender]'" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.npz"]


def test_formats_doc_names_every_result_json_field(tracked, tmp_path):
    """docs/FORMATS.md describes every field the result JSON holds (top level, tracks, frames, persons, summary)."""
    from pathlib import Path

    rec, _ = tracked
    doc = json.loads(to_json(rec, tmp_path / "r.json", extra={"summary": {"frames": 1, "fit_ms": 1.0,
                                                                          "detect_ms": None}}).read_text())  # fmt: skip
    keys = set(doc) | set(doc["tracks"][0]) | set(doc["frames"][0]) | set(doc["summary"]) | set(doc["camera"])
    keys |= {k for f in doc["frames"] for p in f["persons"] for k in p}
    text = (Path(__file__).resolve().parents[1] / "docs" / "FORMATS.md").read_text()
    missing = sorted(k for k in keys if f"`{k}`" not in text and f'"{k}"' not in text)
    assert not missing, f"docs/FORMATS.md does not describe {missing}"
