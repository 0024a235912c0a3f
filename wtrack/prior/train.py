"""Train the human skeleton's pose prior from CMU motion capture: retarget every clip to the skeleton's joint
angles (batched inverse kinematics), then fit a mixture of Gaussians by EM.

    python -m wtrack.prior.train --shared ../shared [--out wtrack/data/priors/human26_cmu_gmm.npz]

Data: ``data/mocap/cmu_train.tar.xz`` (91 CMU clips, three rigs; CMU: free for all uses) — never the Bandai Namco
clips (CC BY-NC: evaluation only). ``HELD_OUT`` clips are kept out of training: the evaluation's scenes with poses
far from standing are built from them, and the held-out log-likelihood is reported.

Retargeting: each frame's skeleton pose is the least-squares fit of the skeleton's FK (with its segment scales
free) to the clip's joint and site positions (:func:`wtrack.eval.mocap.load_clip`), by damped Gauss–Newton with
a finite-difference Jacobian, vectorised over frames. Each clip is also mirrored left↔right (a prior should not
prefer one side), and frames the fit misses by more than ``MAX_FIT_M`` are dropped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
import os
import sys
import tarfile
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..eval.mocap import load_clip
from ..kernels import DofKind
from ..skeleton import Skeleton, load_skeleton
from . import PRIOR_DIR, PosePrior

HELD_OUT = ("02_03", "05_05", "06_14", "10_03", "13_29", "13_41", "14_31")
"""Clips never trained on: a run, a dance with a raised leg, a dribble and shot, a kick, squats and bends, a jump, a
sit-down and stand-up."""
FPS = 7.5
"""Frames per second taken from each clip (neighbouring frames at 120 fps add nothing to a per-frame prior)."""
REG = 1e-3
"""Variance [rad²] added to each component's covariance: the retargeting and the rigs differ by a few degrees."""
MAX_FIT_M = 0.04
"""A retargeted frame whose mean joint error exceeds this [m] is dropped (a rig the skeleton cannot follow)."""
# World (Z up) from the skeleton's body frame (Y up, Z forward, X left).
WORLD_FROM_BODY_Q = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])  # (x, y, z, w): +90° about X


UNSEEN = ("head.", "l_wrist.", "r_wrist.", "l_toe.", "r_toe.", "neck.ry")
"""DOFs motion capture does not show (no marker beyond the wrist or the ball of the foot; the face sites are placed
from the neck and the shoulders): the retargeted angles would be the fit's ridge, not motion, so the prior leaves
them to the simple pull toward the rest pose."""


def prior_dofs(skeleton: Skeleton) -> np.ndarray:
    """The DOFs a pose prior covers: rotations of every joint but the root, less ``UNSEEN``, [n] int."""
    rot = (skeleton.dof_joint > 0) & (skeleton.dof_kind == DofKind.ROTATION)
    seen = np.array([not n.startswith(UNSEEN) for n in skeleton.dof_names])
    return np.flatnonzero(rot & seen)


def retarget(
    skeleton: Skeleton, targets: np.ndarray, size: float, iterations: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Skeleton DOFs [F, D] fitting site positions ``targets`` [F, S, 3] [m] (NaN where unknown), world frame.

    Returns the DOFs and each frame's mean site error [m] [F]. Segment scales are free (within ±25 %) so the
    rig's proportions do not bend the angles; joint limits are enforced by projection.
    """
    F, S, _ = targets.shape
    D = skeleton.dof_count
    mask = np.isfinite(targets[..., 0])
    tgt = np.where(mask[..., None], targets, 0.0)
    sites = np.arange(S)
    scale = skeleton.dof_kind == DofKind.SCALE
    lo = np.where(scale, -0.25, skeleton.dof_lower)
    hi = np.where(scale, 0.25, skeleton.dof_upper)
    # Ridge: pulls DOFs the sites cannot tell apart (spine vs chest, clavicle vs shoulder) toward zero.
    ridge = np.where(scale, 1e-4 / 0.1**2, 1e-5)
    ridge[:6] = 0.0

    def residual(dof):
        pos, rot = skeleton.forward_kinematics(dof, size, WORLD_FROM_BODY_Q)
        r = skeleton.site_positions(pos, rot, size, sites) - tgt
        return np.where(mask[..., None], r, 0.0).reshape(F, -1)

    dof = np.zeros((F, D))
    pelvis = targets[:, skeleton.site_index("pelvis")] if "pelvis" in skeleton.site_names else None
    li, ri = skeleton.site_index("l_hip"), skeleton.site_index("r_hip")
    left = targets[:, li] - targets[:, ri]
    # Root translation in the body frame's parent (world), yaw from the hips (body X is the person's left).
    dof[:, 0:3] = pelvis if pelvis is not None else 0.5 * (targets[:, li] + targets[:, ri])
    yaw_dof = int(skeleton.joint_dof_start[0]) + 3 + [a @ [0, 1, 0] for a in skeleton.dof_axis[3:6]].index(1.0)
    dof[:, yaw_dof] = np.arctan2(left[:, 1], left[:, 0])
    dof = np.nan_to_num(dof)
    lam = np.full(F, 1e-3)
    r = residual(dof)
    cost = np.sum(r * r, axis=1) + np.sum(ridge * dof * dof, axis=1)
    eps = 1e-5
    for _ in range(iterations):
        Jt = np.empty((F, D, r.shape[1]))
        for d in range(D):
            dd = dof.copy()
            dd[:, d] += eps
            Jt[:, d] = (residual(dd) - r) / eps
        H = np.einsum("fdi,fei->fde", Jt, Jt) + np.eye(D) * ridge
        g = np.einsum("fdi,fi->fd", Jt, r) + ridge * dof
        Hd = H + (lam[:, None] * np.diagonal(H, axis1=1, axis2=2) + 1e-9)[..., None] * np.eye(D)
        step = -np.linalg.solve(Hd, g[..., None])[..., 0]
        trial = np.clip(dof + step, lo, hi)
        rt = residual(trial)
        ct = np.sum(rt * rt, axis=1) + np.sum(ridge * trial * trial, axis=1)
        better = ct < cost
        dof = np.where(better[:, None], trial, dof)
        r = np.where(better[:, None], rt, r)
        cost = np.where(better, ct, cost)
        lam = np.where(better, lam * 0.3, lam * 10.0).clip(1e-7, 1e7)
    err = np.linalg.norm(r.reshape(F, S, 3), axis=-1)
    mean_err = np.sum(err * mask, axis=1) / np.maximum(mask.sum(axis=1), 1)
    return dof, mean_err


def mirrored(skeleton: Skeleton, sites: np.ndarray) -> np.ndarray:
    """Sites [F, S, 3] of the left↔right mirror image (x negated in the world, l_/r_ sites swapped)."""
    out = sites.copy()
    out[..., 0] *= -1.0
    names = skeleton.site_names
    swap = [names.index(_other_side(n)) if _other_side(n) in names else i for i, n in enumerate(names)]
    return out[:, swap]


def _other_side(name: str) -> str:
    if name.startswith("l_"):
        return "r_" + name[2:]
    if name.startswith("r_"):
        return "l_" + name[2:]
    return name


def fit_gmm(x: np.ndarray, components: int, rng: np.random.Generator, iterations: int = 200,
            reg: float = REG) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:  # fmt: skip
    """EM for a full-covariance mixture: weights [K], means [K, n], covariances [K, n, n], mean log-likelihood.

    ``reg`` [rad²] is added to every covariance's diagonal (angles the data never moves stay finite).
    """
    N, n = x.shape
    # k-means++ seeding
    centres = [x[rng.integers(N)]]
    for _ in range(components - 1):
        d2 = np.min([np.sum((x - c) ** 2, axis=1) for c in centres], axis=0)
        centres.append(x[rng.choice(N, p=d2 / d2.sum())])
    mu = np.array(centres)
    cov = np.repeat(np.cov(x.T)[None] + reg * np.eye(n), components, axis=0)
    w = np.full(components, 1.0 / components)
    prev = -np.inf
    ll = prev
    for _ in range(iterations):
        logp = _component_logpdf(x, w, mu, cov)  # [N, K]
        m = logp.max(axis=1, keepdims=True)
        lse = m[:, 0] + np.log(np.exp(logp - m).sum(axis=1))
        ll = float(lse.mean())
        resp = np.exp(logp - lse[:, None])
        nk = resp.sum(axis=0) + 1e-9
        w = nk / N
        mu = (resp.T @ x) / nk[:, None]
        for k in range(components):
            d = x - mu[k]
            cov[k] = (resp[:, k, None] * d).T @ d / nk[k] + reg * np.eye(n)
        if ll - prev < 1e-5:
            break
        prev = ll
    return w, mu, cov, ll


def _component_logpdf(x, w, mu, cov) -> np.ndarray:
    n = x.shape[1]
    out = np.empty((x.shape[0], len(w)))
    for k in range(len(w)):
        L = np.linalg.cholesky(cov[k])
        z = np.linalg.solve(L, (x - mu[k]).T)
        norm = np.sum(np.log(np.diag(L))) + 0.5 * n * np.log(2 * np.pi)
        out[:, k] = np.log(w[k]) - 0.5 * np.sum(z * z, axis=0) - norm
    return out


def mixture_loglik(x: np.ndarray, w, mu, cov) -> float:
    """Mean log-likelihood of rows x under the mixture."""
    logp = _component_logpdf(x, w, mu, cov)
    m = logp.max(axis=1, keepdims=True)
    return float(np.mean(m[:, 0] + np.log(np.exp(logp - m).sum(axis=1))))


def clip_angles(skeleton: Skeleton, path: Path) -> tuple[np.ndarray, dict]:
    """Prior-DOF angles [2F, n] of one clip and its mirror image, and a summary of the fit."""
    clip = load_clip(path, fps=FPS)
    rows, errs = [], []
    for sites in (clip.sites, mirrored(skeleton, clip.sites)):
        dof, err = retarget(skeleton, sites, clip.stature)
        keep = err < MAX_FIT_M
        rows.append(dof[keep][:, prior_dofs(skeleton)])
        errs.append(err)
    err = np.concatenate(errs)
    return np.concatenate(rows), {"frames": int(clip.frames), "kept": int(sum(len(r) for r in rows)),
                                  "median_fit_mm": round(float(np.median(err)) * 1000, 1)}  # fmt: skip


def _clip_job(path: Path):
    try:
        return clip_angles(load_skeleton(), path)
    except ValueError as e:
        return None, {"skipped": str(e).split(": ", 1)[-1][:100]}


@contextlib.contextmanager
def training_clips(archive: Path) -> Iterator[list[Path]]:
    """The BVH clips of ``cmu_train.tar.xz``, sorted, unpacked into a temporary folder for the ``with`` block."""
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, filter="data")
        yield sorted(Path(tmp).glob("cmu_train/*.bvh"))


def _retarget_all(archive: Path, jobs: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """Prior-DOF angles of the training and the held-out clips, and a per-clip report (each worker loads the
    human skeleton itself)."""
    train, held, report = [], [], {}
    with training_clips(archive) as files:
        with multiprocessing.Pool(jobs) as pool:
            results = pool.imap(_clip_job, files)
            for i, (f, (x, info)) in enumerate(zip(files, results, strict=True)):
                if x is None:  # a rig the loader cannot read, or units it cannot tell
                    report[f.stem] = info
                    print(f"[{i + 1}/{len(files)}] {f.stem}: skipped ({info['skipped']})", file=sys.stderr)
                    continue
                (held if f.stem in HELD_OUT else train).append(x)
                report[f.stem] = info | {"held_out": f.stem in HELD_OUT}
                print(f"[{i + 1}/{len(files)}] {f.stem}: {info}", file=sys.stderr)
    return np.concatenate(train), np.concatenate(held), report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wtrack.prior.train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", default="../shared", help="the shared data folder (holds data/mocap/cmu_train.tar.xz)")
    ap.add_argument("--out", default=str(PRIOR_DIR / "human26_cmu_gmm.npz"), help="prior file to write")
    ap.add_argument("--components", type=int, default=8, help="Gaussians in the mixture")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=max(1, os.cpu_count() or 1), help="worker processes")
    ap.add_argument("--reg", type=float, default=REG, help="variance added to every component [rad²]")
    ap.add_argument("--angles", help="cache of the retargeted angles (.npz): read when present, else written")
    args = ap.parse_args(argv)
    archive = Path(args.shared) / "data" / "mocap" / "cmu_train.tar.xz"
    if not archive.is_file():
        print(f"error: {archive} not found (give --shared)", file=sys.stderr)
        return 2
    skeleton = load_skeleton()
    t0 = time.time()
    cache = Path(args.angles) if args.angles else None
    if cache is not None and cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            xt, xh, report = z["train"], z["held"], json.loads(str(z["report"]))
    else:
        xt, xh, report = _retarget_all(archive, args.jobs)
        if cache is not None:
            np.savez_compressed(cache, train=xt, held=xh, report=np.array(json.dumps(report)))
    rng = np.random.default_rng(args.seed)
    w, mu, cov, ll = fit_gmm(xt, args.components, rng, reg=args.reg)
    ll_held = mixture_loglik(xh, w, mu, cov)
    prec = np.linalg.inv(cov)
    const = -2.0 * np.log(w) + np.linalg.slogdet(cov)[1]
    const -= const.min()
    names = [skeleton.dof_names[d] for d in prior_dofs(skeleton)]
    prov = {
        "what": f"{args.components}-component full-covariance Gaussian mixture over {len(names)} joint angles [rad]",
        "skeleton": skeleton.name,
        "data": "CMU Graphics Lab Motion Capture Database, cmu_train (mocap.cs.cmu.edu; free for all uses)",
        "citation": "The data used in this project was obtained from mocap.cs.cmu.edu. "
        "The database was created with funding from NSF EIA-0196217.",
        "not_used": "Bandai Namco clips (CC BY-NC 4.0): evaluation only",
        "held_out": list(HELD_OUT),
        "fps": FPS,
        "regularisation_rad2": args.reg,
        "mirrored": True,
        "frames_train": int(len(xt)),
        "frames_held_out": int(len(xh)),
        "loglik_train": round(ll, 3),
        "loglik_held_out": round(ll_held, 3),
        "trained_by": "python -m wtrack.prior.train",
        "clips": report,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    PosePrior(names, mu, prec, const, prov).save(out)
    print(json.dumps({k: v for k, v in prov.items() if k != "clips"}, indent=1))
    print(f"wrote {out} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
