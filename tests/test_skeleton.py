"""Skeleton files: validation messages, layouts, personalisation."""

from __future__ import annotations

import copy
import json
from importlib import resources

import numpy as np
import pytest

from wtrack import load_skeleton
from wtrack.model import person_offsets
from wtrack.skeleton import DOF_TYPES

LAYOUTS = ("coco17", "body25", "halpe26")
LAYOUT_SIZES = {"coco17": 17, "body25": 25, "halpe26": 26, "coco18": 18}


@pytest.fixture(scope="module")
def human_doc():
    from importlib import resources

    return json.loads((resources.files("wtrack") / "data" / "skeletons" / "human26.json").read_text())


def test_default_skeleton_size():
    """The default human skeleton has the paper's size: 26 joints, 25 bones, 40-55 joint DOFs, plus segment scales."""
    skel = load_skeleton()
    assert skel.joint_count == 26
    assert int(np.sum(skel.bone_lengths() > 0)) == 25
    assert 40 <= skel.joint_dof_total <= 55
    assert skel.joint_parent[0] == -1 and np.all(skel.joint_parent[1:] < np.arange(1, 26))
    assert sum(DOF_TYPES[t] for t in skel.joint_dof_type) == skel.joint_dof_total
    assert skel.dof_count - skel.joint_dof_total == 9  # scale groups, each bounded
    scaled = skel.joint_scale_dof >= 0
    # Every bone but the clavicles, which rise to shoulder height (see the shoulder-scale test below).
    unscaled = {skel.joint_names[j] for j in np.flatnonzero(~scaled)}
    assert unscaled == {"pelvis", "l_clavicle", "r_clavicle"}, unscaled
    assert np.all(skel.dof_upper[skel.joint_dof_total :] <= 0.5)
    # The widths across the body, whose frames count as a fraction of a frame's evidence (width_evidence).
    assert [n for n, w in zip(skel.dof_names, skel.dof_width, strict=True) if w] == ["scale.shoulders", "scale.hips"]


def test_rest_pose_is_one_stature_tall():
    """Rest pose spans 1.0 H from toe/heel to vertex; hip joint height is Winter's 0.530 H."""
    skel = load_skeleton()
    assert skel.rest_extent() == pytest.approx(1.0, abs=1e-3)
    pos = skel.rest_joint_positions()
    floor = pos[:, 1].min()
    assert pos[skel.joint_index("l_hip"), 1] - floor == pytest.approx(0.530, abs=1e-3)
    assert pos[skel.joint_index("l_shoulder"), 1] - floor == pytest.approx(0.818, abs=1e-3)


@pytest.mark.parametrize("layout", LAYOUTS + ("coco18",))
def test_every_keypoint_maps_to_a_site(layout):
    """Every keypoint of each layout resolves to a joint or a site fixed on a bone."""
    skel = load_skeleton()
    sites = skel.layout_sites(layout)
    assert len(sites) == LAYOUT_SIZES[layout]
    assert np.all((sites >= 0) & (sites < skel.site_count))
    assert len(set(sites.tolist())) == len(sites)  # no two keypoints on the same site


def test_personalised_bone_lengths_are_table_fractions_times_height(human_doc):
    """Bone lengths of a personalised skeleton equal the file's fractions × height, for several heights."""
    skel = load_skeleton()
    fractions = np.array([j.get("length", 0.0) for j in human_doc["joints"]])
    for h in (1.52, 1.70, 1.93):
        np.testing.assert_allclose(skel.bone_lengths(h), fractions * h, rtol=1e-9, atol=1e-12)
        bones, kps = person_offsets(skel, "coco17", h)
        np.testing.assert_allclose(np.linalg.norm(bones, axis=-1), fractions * h, atol=1e-12)
        assert kps.shape == (17, 3)
    batch = skel.bone_offsets(np.array([1.5, 1.8]))
    np.testing.assert_allclose(np.linalg.norm(batch, axis=-1), np.outer([1.5, 1.8], fractions), atol=1e-12)
    # Named table values (Winter 2009): upper arm 0.186 H, thigh 0.245 H, shank 0.246 H.
    h = 1.80
    lengths = dict(zip(skel.joint_names, skel.bone_lengths(h), strict=True))
    assert lengths["l_elbow"] == pytest.approx(0.186 * h)
    assert lengths["r_knee"] == pytest.approx(0.245 * h)
    assert lengths["l_ankle"] == pytest.approx(0.246 * h)


def _write(tmp_path, doc, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps(doc))
    return p


def _joint(doc, name):
    return next(j for j in doc["joints"] if j["name"] == name)


BAD_CASES = {
    "cycle": (lambda d: _joint(d, "spine").update(parent="chest"), "spine", "cycle"),
    "unknown_parent": (lambda d: _joint(d, "l_knee").update(parent="l_thigh"), "l_knee", "unknown parent 'l_thigh'"),
    "parent_after_child": (
        lambda d: d["joints"].insert(1, d["joints"].pop(d["joints"].index(_joint(d, "l_knee")))),
        "l_knee",
        "listed after its child",
    ),
    "negative_length": (lambda d: _joint(d, "r_elbow").update(length=-0.186), "r_elbow", "negative length"),
    "unknown_dof": (lambda d: _joint(d, "l_wrist").update(dof="saddle"), "l_wrist", "unknown DOF type 'saddle'"),
    "width_not_a_flag": (
        lambda d: next(g for g in d["scale_groups"] if g["name"] == "shoulders").update(width="yes"),
        "shoulders",
        "width must be true or false",
    ),
    "min_gt_max": (
        lambda d: _joint(d, "r_knee").update(limits_deg=[[120, -5]]),
        "r_knee",
        "limit min 120 > max -5",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_skeleton_files_name_file_joint_and_problem(tmp_path, human_doc, case):
    """Each malformed skeleton raises ValueError naming the file, the joint and the problem."""
    mutate, joint, problem = BAD_CASES[case]
    doc = copy.deepcopy(human_doc)
    mutate(doc)
    path = _write(tmp_path, doc, f"{case}.json")
    with pytest.raises(ValueError) as exc:
        load_skeleton(path)
    msg = str(exc.value)
    assert str(path) in msg
    assert f"'{joint}'" in msg
    assert problem in msg


INIT_CASES = {
    "one_depth_end": (lambda d: d["init"].update(depth_segment=[["pelvis", "l_hip"]]), "init.depth_segment"),
    "half_a_pair": (lambda d: d["init"]["left_right"].__setitem__(1, ["l_hip"]), "init.left_right"),
    "names_not_groups": (lambda d: d["init"].update(upright="l_hip"), "init.upright"),
}


@pytest.mark.parametrize("case", sorted(INIT_CASES))
def test_malformed_init_groups_are_refused_naming_the_file(tmp_path, human_doc, case):
    """The init groups' shapes are checked on loading (found by the skeleton fuzz: a depth segment with one end
    and a left/right pair of one name ended in a message naming neither the file nor the entry)."""
    mutate, where = INIT_CASES[case]
    doc = copy.deepcopy(human_doc)
    mutate(doc)
    path = _write(tmp_path, doc, f"{case}.json")
    with pytest.raises(ValueError) as exc:
        load_skeleton(path)
    assert str(path) in str(exc.value) and where in str(exc.value)


def test_unreadable_and_malformed_json(tmp_path):
    """Missing files and broken JSON give a ValueError with the path, not a traceback from json."""
    with pytest.raises(ValueError, match="cannot read"):
        load_skeleton(tmp_path / "nope.json")
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(ValueError, match="broken.json: not valid JSON"):
        load_skeleton(p)
    with pytest.raises(ValueError, match="unknown skeleton 'octopus'"):
        load_skeleton("octopus")


def test_unknown_layout_lists_known():
    """Asking for a layout the skeleton lacks names the known ones."""
    with pytest.raises(ValueError, match="coco17"):
        load_skeleton().layout_sites("mpii16")


@pytest.mark.parametrize("name", ["left knee", "l/knee", "", "knee\\n"])
def test_joint_names_that_break_bvh_or_usd_are_refused(tmp_path, name):
    """Joint names with spaces, '/' or control characters (a broken BVH, a wrong UsdSkel hierarchy) are refused."""
    doc = json.loads((resources.files("wtrack") / "data" / "skeletons" / "human26.json").read_text())
    doc["joints"][5]["name"] = name
    p = tmp_path / "s.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="s.json.*(names use letters|non-empty)"):
        load_skeleton(p)


def test_stature_follows_the_segment_scales():
    """Skeleton.stature: the rest skeleton's vertical extent with segment scales applied, against FK of it."""
    from wtrack.kernels import DofKind

    skel = load_skeleton()
    scale = np.flatnonzero(skel.dof_kind == DofKind.SCALE)
    rng = np.random.default_rng(0)
    sites = np.arange(skel.site_count)
    for _ in range(5):
        dof = np.zeros(skel.dof_count)
        dof[scale] = rng.uniform(-0.1, 0.1, len(scale))
        jp, jr = skel.forward_kinematics(dof, 1.8, np.array([0.0, 0.0, 0.0, 1.0]))
        y = skel.site_positions(jp, jr, 1.8, sites)[:, 1]
        assert skel.stature(1.8, dof) == pytest.approx(y.max() - y.min(), rel=2e-3)
    assert skel.stature(1.8, np.zeros(skel.dof_count)) == pytest.approx(1.8 * skel.rest_extent())


def test_the_shoulder_scale_narrows_the_shoulders_without_lowering_them():
    """scale.shoulders changes the shoulders' width only: a narrower person's shoulder joints stay level with the
    neck (which a detector puts at the shoulders' mid-point). It used to scale the clavicles too, which rise from the
    chest to shoulder height, so narrowing lowered the shoulders (by 5 cm at −0.4 on a 1.5 m person); the fit then
    kept the table's width and turned the shoulders in depth (motion-capture rigs with shoulders 0.135 of stature
    apart, against the table's 0.22, were fitted 0.33 m wide)."""
    skel = load_skeleton()
    base = np.array([0.0, 0.0, 0.0, 1.0])  # body frame = camera frame: y is up
    ls, rs, neck = (skel.joint_index(n) for n in ("l_shoulder", "r_shoulder", "neck"))
    dof = np.zeros(skel.dof_count)
    rest, _ = skel.forward_kinematics(dof, 1.5, base)
    dof[skel.dof_names.index("scale.shoulders")] = -0.4
    narrow, _ = skel.forward_kinematics(dof, 1.5, base)
    for j in (ls, rs):
        np.testing.assert_allclose(narrow[j, 1], rest[j, 1], atol=1e-9)  # [m]
    assert narrow[ls, 1] == pytest.approx(narrow[neck, 1], abs=0.005)
    width = lambda p: np.linalg.norm(p[ls] - p[rs])  # noqa: E731
    assert width(narrow) < 0.75 * width(rest)  # the lateral bones shrink by 40%, the clavicles' 2 cm stay


def test_joint_rotations_equal_forward_kinematics():
    """The batched FK (per-frame streaming and the output filter) is the reference FK, for the human and a
    non-human skeleton, batched and single."""
    for skel in (load_skeleton(), load_skeleton("examples/robot_arm.json")):
        rng = np.random.default_rng(4)
        dof = rng.uniform(np.maximum(skel.dof_lower, -1.0), np.minimum(skel.dof_upper, 1.0), (5, skel.dof_count))
        q = rng.normal(size=(5, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        _, rot = skel.forward_kinematics(dof, 1.7, q)
        np.testing.assert_allclose(skel.joint_rotations(dof, q), rot, atol=1e-12)
        np.testing.assert_allclose(skel.joint_rotations(dof[2], q[2]), rot[2], atol=1e-12)
        # The batched positions too (the output filter's FK), segment scales and per-row sizes included.
        size = rng.uniform(1.4, 1.9, 5)
        pos, rot = skel.forward_kinematics(dof, size, q)
        pos_b, rot_b = skel.joint_poses(dof, size, q)
        np.testing.assert_allclose(pos_b, pos, atol=1e-12)
        np.testing.assert_allclose(rot_b, rot, atol=1e-12)
        np.testing.assert_allclose(skel.joint_poses(dof[2], size[2], q[2])[0], pos[2], atol=1e-12)
