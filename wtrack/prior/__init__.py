"""Learned pose priors: a mixture of Gaussians over a skeleton's joint angles, as SMPLify's for SMPL.

The prior's energy of a pose θ is the best component's negative log-likelihood (times two, up to a constant):

    E_P(θ) = min_k [ (θ_S − μ_k)ᵀ P_k (θ_S − μ_k) + c_k ],   c_k = −2 log π_k + log det Σ_k − min_j c_j

over the subset S of the skeleton's DOFs the prior covers (joint rotations; not the root, not segment scales).
Taking the best component rather than the full mixture keeps each term a quadratic (SMPLify does the same), so the
solvers' Gauss–Newton step stays exact for it: ½∇E = P_k δ and ½∇²E = P_k.

A prior is a ``.npz`` file: ``dof_names`` [n] (the DOF names it covers, in order), ``means`` [K, n] [rad],
``precisions`` [K, n, n] [1/rad²], ``constants`` [K] and ``provenance`` (a JSON string: data, licence, held-out
clips, fit settings). A skeleton file names its prior with ``"pose_prior": "<file>"`` (relative to the skeleton
file); a skeleton without one keeps the simple pull toward the rest pose.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PRIOR_DIR = Path(__file__).resolve().parent.parent / "data" / "priors"


@dataclass
class PosePrior:
    """A mixture-of-Gaussians prior over some of a skeleton's DOFs (see the module docstring).

    Attributes:
        dof_names: names of the covered DOFs, [n].
        means: component means [rad], [K, n].
        precisions: inverse covariances [1/rad²], [K, n, n] (symmetric positive definite).
        constants: c_k (≥ 0, the smallest 0), [K].
        provenance: where the prior came from (training data, licence, held-out clips, settings).
    """

    dof_names: list[str]
    means: np.ndarray
    precisions: np.ndarray
    constants: np.ndarray
    provenance: dict = field(default_factory=dict)
    path: str = ""

    @property
    def components(self) -> int:
        return int(self.means.shape[0])

    @property
    def dims(self) -> int:
        return int(self.means.shape[1])

    def dof_indices(self, skeleton_dof_names: list[str]) -> np.ndarray:
        """Index of every covered DOF in a skeleton's DOF vector, [n] int32 (ValueError when one is missing)."""
        index = {n: i for i, n in enumerate(skeleton_dof_names)}
        missing = [n for n in self.dof_names if n not in index]
        if missing:
            raise ValueError(f"{self.path or 'pose prior'}: the skeleton has no DOF {missing[0]!r}")
        return np.array([index[n] for n in self.dof_names], dtype=np.int32)

    def energy(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """E_P and the best component of poses ``theta`` [..., n] [rad]: shapes [...] and [...] (int)."""
        delta = theta[..., None, :] - self.means  # [..., K, n]
        # δᵀPδ per component as one batched matrix product (a three-operand einsum is ~40x slower per frame).
        flat = np.moveaxis(delta.reshape(-1, *delta.shape[-2:]), 1, 0)  # [K, N, n]
        maha = np.moveaxis(np.sum((flat @ self.precisions) * flat, axis=-1), 0, 1)
        maha = maha.reshape(*delta.shape[:-1]) + self.constants
        best = np.argmin(maha, axis=-1)
        return np.take_along_axis(maha, best[..., None], axis=-1)[..., 0], best

    def gradient(self, theta: np.ndarray) -> np.ndarray:
        """∇E_P [1/rad] at poses ``theta`` [..., n] (the best component's; E_P is piecewise quadratic)."""
        _, best = self.energy(theta)
        delta = theta - self.means[best]
        return 2.0 * np.einsum("...ij,...j->...i", self.precisions[best], delta)

    def save(self, path: str | Path) -> None:
        np.savez_compressed(
            path,
            dof_names=np.array(self.dof_names),
            means=self.means.astype(np.float32),
            precisions=self.precisions.astype(np.float32),
            constants=self.constants.astype(np.float32),
            provenance=np.array(json.dumps(self.provenance, indent=1)),
        )


def load_prior(path: str | Path) -> PosePrior:
    """Read a prior file (see the module docstring); ValueError with one line for a file that is not one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [str(n) for n in z["dof_names"]]
            means = np.asarray(z["means"], np.float64)
            prec = np.asarray(z["precisions"], np.float64)
            const = np.asarray(z["constants"], np.float64)
            prov = json.loads(str(z["provenance"])) if "provenance" in z else {}
    except (OSError, KeyError, ValueError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a pose-prior file ({type(e).__name__}: {str(e)[:80]})") from None
    K, n = means.shape if means.ndim == 2 else (0, 0)
    if K == 0 or len(names) != n or prec.shape != (K, n, n) or const.shape != (K,):
        raise ValueError(f"{path}: pose-prior arrays disagree in shape (means {means.shape}, precisions {prec.shape})")
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(prec)) and np.all(np.isfinite(const))):
        raise ValueError(f"{path}: pose prior holds non-finite numbers")
    return PosePrior(names, means, prec, const, prov, str(path))
