"""Placement of new tracks (paper §4.2, Eq. 2–3, facing) and association (§4.3, Eq. 4) as units."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from wtrack import Camera, load_skeleton
from wtrack.association import INFEASIBLE, associate, association_cost
from wtrack.placement import facing_bases, root_from_torso
from wtrack.roles import LayoutRoles

DEPTH_TOL = 0.03  # Eq. 2 reads depth from the torso's pixel length: exact up to perspective foreshortening
HEADING_TOL_DEG = 360 / 16 / 2 + 1  # facing_bases searches 16 headings


def _body_to_camera(yaw: float) -> np.ndarray:
    """Rotation body → camera of an upright person (body y up = camera −y) turned by ``yaw`` about up; yaw 0
    faces the camera (body +z along camera −z)."""
    face = np.diag([1.0, -1.0, -1.0])  # body x, y, z → camera x, −y, −z (a half turn about x)
    return face @ Rotation.from_euler("y", yaw).as_matrix()


def _person(yaw: float, root: np.ndarray, size: float = 1.75, layout: str = "body25"):
    """Rest-pose keypoints [1, K, 2] of one person at ``root`` (camera frame) and the pieces that made them."""
    skel = load_skeleton()
    roles = LayoutRoles.build(skel, layout)
    cam = Camera.from_fov(1280, 720, 60.0)
    x = root + (roles.rest_kp * size) @ _body_to_camera(yaw).T
    px = cam.project(x)[None]
    return cam, roles, px, np.ones(px.shape[:2])


@pytest.mark.parametrize("depth", [2.5, 5.0, 9.0])
def test_root_from_torso_is_eq2_and_eq3(depth):
    """Eq. 2 recovers the depth from the torso's pixel length; Eq. 3 puts the root on the 2D root's viewing ray;
    the depth scales with the assumed torso fraction (the paper's 0.3·H)."""
    root = np.array([0.4, -0.2, depth])
    cam, roles, px, w = _person(0.0, root)
    got = root_from_torso(cam, px, w, roles, np.array([1.75]), None)[0]
    assert abs(got[2] - depth) / depth < DEPTH_TOL
    np.testing.assert_allclose(cam.project(got), cam.project(root), atol=1.0)  # on the root's ray (1 px)
    paper = root_from_torso(cam, px, w, roles, np.array([1.75]), 0.3)[0]
    assert paper[2] / got[2] == pytest.approx(0.3 / roles.depth_length, rel=1e-9)


@pytest.mark.parametrize("yaw_deg", [0, 90, 180, -90, 45])
def test_facing_is_found_for_front_back_and_side_views(yaw_deg):
    """The initial facing matches the person's true heading: facing the camera, away from it, or side-on."""
    root = np.array([0.0, 0.0, 4.0])
    cam, roles, px, w = _person(np.radians(yaw_deg), root)
    q = facing_bases(cam, root[None], px, w, roles, np.array([1.75]))[0]
    got = Rotation.from_quat(q).as_matrix()
    angle = np.degrees(Rotation.from_matrix(got.T @ _body_to_camera(np.radians(yaw_deg))).magnitude())
    assert angle < HEADING_TOL_DEG


def test_association_cost_is_eq4_normalised_by_size():
    """Eq. 4: the confidence-weighted mean keypoint distance over the track's pixel size; missing keypoints
    (confidence 0) do not count."""
    rng = np.random.default_rng(0)
    pred = rng.uniform(0, 500, (2, 17, 2))
    det = pred[::-1] + np.array([6.0, 8.0])  # 10 px from the other track's prediction
    conf = np.ones((2, 17))
    conf[0, 3] = 0.0
    det[0, 3] += 1000.0  # a wild but missing keypoint
    cost = association_cost(pred, np.array([100.0, 200.0]), det, conf)
    assert cost.shape == (2, 2)
    assert cost[1, 0] == pytest.approx(10.0 / 200.0)
    assert cost[0, 1] == pytest.approx(10.0 / 100.0)
    assert cost[0, 0] > 1.0 and cost[1, 1] > 0.5


def test_association_cost_with_a_limit_is_exact_within_it():
    """With ``limit``, pairs at or below it have the exact cost and the rest a lower bound still above it: a crowd
    matches the same as with every pair computed."""
    rng = np.random.default_rng(3)
    pred = rng.uniform(0, 1200, (40, 1, 2)) + rng.normal(0, 40, (40, 25, 2))
    det = pred[rng.permutation(40)[:30]] + rng.normal(0, 15, (30, 25, 2))
    conf = rng.uniform(0, 1, (30, 25)) * (rng.uniform(size=(30, 25)) > 0.2)
    size = rng.uniform(150, 400, 40)
    exact = association_cost(pred, size, det, conf)
    bounded = association_cost(pred, size, det, conf, limit=0.5)
    near = exact <= 0.5
    assert 30 <= near.sum() < exact.size // 4  # the test means something: both kinds of pair occur
    np.testing.assert_allclose(bounded[near], exact[near], rtol=1e-5)
    assert np.all(bounded[~near] > 0.5) and np.all(bounded[~near] <= exact[~near] * (1 + 1e-6))


def test_associate_is_hungarian_with_a_gate():
    """The matching minimises the total cost (not greedily), refuses pairs above the gate, and reports the rest."""
    cost = np.array([[0.10, 0.12, 9.0], [0.11, 0.40, 9.0]])  # greedy would give 0-0 and then 1-1 (0.50 total)
    matches, unmatched_det, unmatched_tracks = associate(cost, gate=0.3)
    assert sorted(matches) == [(0, 1), (1, 0)]
    assert unmatched_det == [2] and unmatched_tracks == []
    matches, unmatched_det, unmatched_tracks = associate(np.array([[0.5, np.nan]]), gate=0.3)
    assert matches == [] and unmatched_det == [0, 1] and unmatched_tracks == [0]
    assert associate(np.zeros((0, 3)), 0.3) == ([], [0, 1, 2], [])
    assert INFEASIBLE > 1e3


def test_a_track_may_stay_unmatched_rather_than_take_a_neighbours_candidate():
    """The salsa couple under correlated noise (frame 126 of one draw): the occluded dancer's candidate is far off
    (0.52, beyond the gate) and the two tracks took each other's candidates (0.32 + 0.38, both within the gate)
    rather than one staying unmatched. With a miss cost the nearer dancer keeps theirs and the other waits."""
    cost = np.array([[0.519, 0.318], [0.378, 0.021]]) + 0.125  # Eq. 4 plus the neutral appearance term
    cost[0, 0] = np.inf  # beyond the Eq. 4 gate
    swapped, _, _ = associate(cost, gate=1.0)
    assert sorted(swapped) == [(0, 1), (1, 0)]
    kept, unmatched_det, unmatched_tracks = associate(cost, gate=1.0, miss=0.625)
    assert kept == [(1, 1)] and unmatched_det == [0] and unmatched_tracks == [0]
    # A lone pair within the gate is still made; one dearer than the miss is not.
    assert associate(np.array([[0.6]]), gate=1.0, miss=0.625)[0] == [(0, 0)]
    assert associate(np.array([[0.7]]), gate=1.0, miss=0.625)[0] == []


def test_a_dense_crowd_gets_the_same_costs_computed_all_at_once():
    """Where many pairs pass the limit (a crowd packed into the image) every pair is computed at once, in blocks;
    the costs are those of the pair-by-pair computation, and the tracks' overlap costs (merging) alike."""
    from wtrack.association import DENSE_FRACTION, overlap_cost

    rng = np.random.default_rng(5)
    pred = rng.uniform(400, 600, (30, 1, 2)) + rng.normal(0, 30, (30, 25, 2))  # everyone within a person's size
    det = pred[rng.permutation(30)] + rng.normal(0, 10, (30, 25, 2))
    conf = rng.uniform(0, 1, (30, 25)) * (rng.uniform(size=(30, 25)) > 0.2)
    size = rng.uniform(150, 400, 30)
    bounded = association_cost(pred, size, det, conf, limit=0.5)
    assert (bounded <= 0.5).mean() > DENSE_FRACTION  # the dense path is the one taken
    d = np.linalg.norm(pred[:, None] - det[None], axis=-1)  # [T, M, K]
    exact = (d * conf[None]).sum(-1) / conf.sum(1)[None] / size[:, None]
    np.testing.assert_allclose(bounded, exact, rtol=1e-5)
    i, j = np.nonzero(~np.eye(30, dtype=bool))
    dense = overlap_cost(pred, conf, size, i, j)  # every pair: dense
    sparse = np.concatenate([overlap_cost(pred, conf, size, i[k : k + 5], j[k : k + 5]) for k in range(0, len(i), 5)])
    both = np.minimum(conf[i], conf[j])
    want = (both * np.linalg.norm(pred[i] - pred[j], axis=-1)).sum(-1) / both.sum(-1) / size[i]
    np.testing.assert_allclose(dense, want, rtol=1e-5)
    np.testing.assert_allclose(sparse, want, rtol=1e-9)
