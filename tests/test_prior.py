"""The learned pose prior: the shipped file, its loader, its gradient, and that it prefers real poses."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from wtrack import TrackerConfig, load_skeleton
from wtrack.model import config_prior, model_for_config
from wtrack.prior import load_prior
from wtrack.prior.train import HELD_OUT, UNSEEN, fit_gmm, prior_dofs, retarget

SHARED = Path(__file__).resolve().parents[2] / "shared"
ARCHIVE = SHARED / "data" / "mocap" / "cmu_train.tar.xz"


def test_shipped_prior_names_its_data_and_fits_the_skeleton():
    skel = load_skeleton()
    prior = load_prior(skel.pose_prior)
    assert prior.components >= 4
    assert prior.dof_names == [skel.dof_names[d] for d in prior_dofs(skel)]
    assert not any(n.startswith(UNSEEN) for n in prior.dof_names)
    prov = prior.provenance
    assert "CMU" in prov["data"] and "mocap.cs.cmu.edu" in prov["citation"]
    assert "Bandai" in prov["not_used"] and not any("bandai" in c.lower() for c in prov["clips"])
    assert set(prov["held_out"]) == set(HELD_OUT) and all(prov["clips"][c]["held_out"] for c in HELD_OUT)
    # The prior generalises: held-out poses are nearly as likely as training poses (per-frame log-likelihood).
    assert prov["loglik_held_out"] > prov["loglik_train"] - 0.5 * prior.dims
    for p in prior.precisions:
        np.testing.assert_allclose(p, p.T, atol=1e-3 * np.abs(p).max())
        assert np.linalg.eigvalsh(p).min() > 0
    assert prior.constants.min() == 0.0


def test_prior_gradient_matches_finite_differences():
    prior = load_prior(load_skeleton().pose_prior)
    rng = np.random.default_rng(0)
    for _ in range(5):
        theta = prior.means[rng.integers(prior.components)] + rng.normal(0, 0.2, prior.dims)
        g = prior.gradient(theta)
        fd = np.empty(prior.dims)
        for i in range(prior.dims):
            e = np.zeros(prior.dims)
            e[i] = 1e-6
            fd[i] = (prior.energy(theta + e)[0] - prior.energy(theta - e)[0]) / 2e-6
        np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-4 * np.abs(g).max())


def test_config_chooses_the_prior_and_the_model_carries_it():
    skel = load_skeleton()
    model = model_for_config(skel, "body25", TrackerConfig().resolved(skel))
    prior = config_prior(skel, TrackerConfig())
    assert model.arrays.prior_const.shape[0] == prior.components
    # The learned prior replaces the pull toward the rest pose on the DOFs it covers, and only there.
    pull = model.arrays.dof_prior.numpy()
    covered = prior.dof_indices(skel.dof_names)
    assert np.all(pull[covered] == 0) and pull[skel.dof_names.index("head.rx")] > 0
    off = model_for_config(skel, "body25", TrackerConfig(pose_prior="none").resolved(skel))
    assert off.arrays.prior_const.shape[0] == 0 and off.arrays.dof_prior.numpy()[covered].min() > 0
    assert config_prior(skel, TrackerConfig.paper()) is None


def test_bad_prior_files_are_one_line_errors(tmp_path):
    cases = {
        "text.npz": lambda p: p.write_text("not a zip"),
        "missing.npz": lambda p: np.savez(p, means=np.zeros((2, 3))),
        "shape.npz": lambda p: np.savez(
            p,
            dof_names=np.array(["a", "b"]),
            means=np.zeros((2, 3)),
            precisions=np.zeros((2, 3, 3)),
            constants=np.zeros(2),
        ),  # fmt: skip
        "nan.npz": lambda p: np.savez(
            p,
            dof_names=np.array(["a"]),
            means=np.full((1, 1), np.nan),
            precisions=np.ones((1, 1, 1)),
            constants=np.zeros(1),
        ),  # fmt: skip
    }
    for name, make in cases.items():
        path = tmp_path / name
        make(path)
        with pytest.raises(ValueError) as e:
            load_prior(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_a_skeleton_naming_a_missing_prior_is_refused(tmp_path):
    from importlib import resources

    text = (resources.files("wtrack") / "data" / "skeletons" / "human26.json").read_text()
    doc = json.loads(text)
    doc["pose_prior"] = "nowhere.npz"
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="pose_prior.*no such file"):
        load_skeleton(path)
    doc["pose_prior"] = ""
    path.write_text(json.dumps(doc))
    assert load_skeleton(path).pose_prior == ""
    # A copy of the shipped file, elsewhere, still finds the shipped prior it names.
    doc["pose_prior"] = "../priors/human26_cmu_gmm.npz"
    path.write_text(json.dumps(doc))
    assert Path(load_skeleton(path).pose_prior).name == "human26_cmu_gmm.npz"


def test_em_recovers_a_known_mixture():
    rng = np.random.default_rng(1)
    a = rng.normal([0.0, 0.0], 0.1, (2000, 2))
    b = rng.normal([1.0, -1.0], [0.3, 0.05], (1000, 2))
    w, mu, cov, _ = fit_gmm(np.concatenate([a, b]), 2, rng, reg=1e-6)
    order = np.argsort(mu[:, 0])
    np.testing.assert_allclose(w[order], [2 / 3, 1 / 3], atol=0.02)
    np.testing.assert_allclose(mu[order], [[0, 0], [1, -1]], atol=0.03)
    np.testing.assert_allclose(np.sqrt(np.diagonal(cov[order], axis1=1, axis2=2)), [[0.1, 0.1], [0.3, 0.05]],
                               rtol=0.1)  # fmt: skip


@pytest.mark.skipif(not ARCHIVE.is_file(), reason="needs ../shared/data/mocap/cmu_train.tar.xz")
def test_held_out_squats_beat_their_depth_flipped_twins():
    """Held-out squat frames (never trained on) against the same frames with both thighs flipped in depth (hip
    flexion negated: the monocular ambiguity the prior must settle): the real poses are the likelier ones."""
    from wtrack.eval.runner import _held_out_clip

    skel = load_skeleton()
    prior = load_prior(skel.pose_prior)
    clip = _held_out_clip(SHARED, "13_29")
    dof, err = retarget(skel, clip.sites[930:1130:10], clip.stature)
    assert np.median(err) < 0.03
    hips = [skel.dof_names.index(n) for n in ("l_hip.rx", "r_hip.rx")]
    bent = np.abs(dof[:, hips]).min(axis=1) > 0.7
    assert bent.sum() >= 5
    flipped = dof.copy()
    flipped[:, hips] *= -1.0
    idx = prior.dof_indices(skel.dof_names)
    real, twin = prior.energy(dof[bent][:, idx])[0], prior.energy(flipped[bent][:, idx])[0]
    assert np.all(twin > real) and np.median(twin / real) > 1.5


@pytest.mark.skipif(not (SHARED / "data" / "mocap").is_dir(), reason="needs ../shared/data/mocap")
def test_the_table_proportions_are_those_of_the_cmu_rig():
    """The skeleton's shoulder width is the CMU performers' (the humeral heads' distance, not the skin-to-skin
    biacromial breadth, which was 1.18 times wider): on CMU subject 131 (not a training clip) every measured segment
    is within 15% of the table at the performer's stature, and the shoulders within 5%."""
    from wtrack.prior.proportions import SEGMENTS, clip_ratios

    ratios = dict(zip(SEGMENTS, clip_ratios(SHARED / "data/mocap/cmu_bvh11_subject131/131_01.bvh"), strict=True))
    assert abs(ratios["shoulder width"] - 1.0) < 0.05, ratios
    assert all(abs(r - 1.0) < 0.15 for r in ratios.values()), ratios
