"""A straightforward vectorised NumPy (or PyTorch) implementation of the same per-frame solve, for the benchmark.

The baseline of the speed figures, written independently of the kernels: the energy of kernels/energy.py (Welsch
fit term with IRLS weights, limits, smoothness, pose prior), the same projected Levenberg–Marquardt with step
acceptance, vectorised over persons: FK over joints, the analytic Jacobian as one masked cross product, batched
normal equations and batched solves. σ annealing is left out (the benchmark runs tracked frames, where σ is
constant).
"""

from __future__ import annotations

import numpy as np
from wtrack.kernels import DofKind

from wtrack.skeleton import Skeleton, axis_angle_to_matrix, quat_to_matrix


class ReferenceSolver:
    """NumPy or PyTorch LM over persons. ``xp`` is ``numpy`` or ``torch``; arrays are float32 on ``device``."""

    def __init__(self, skel: Skeleton, layout: str, prior: np.ndarray, smooth: np.ndarray, lower, upper,
                 xp=np, device: str = "cpu") -> None:  # fmt: skip
        self.skel, self.xp, self.device = skel, xp, device
        self.kp_joint = skel.site_joint[skel.layout_sites(layout)]
        J, D, K = skel.joint_count, skel.dof_count, len(self.kp_joint)
        # dep[d, k]: keypoint k moves with DOF d (d belongs to an ancestor-or-self of the keypoint's joint, or is
        # the scale of a bone on its chain).
        anc = np.zeros((J, J), bool)
        for j in range(J):
            a = j
            while a >= 0:
                anc[j, a] = True
                a = skel.joint_parent[a]
        dep = np.zeros((D, K), bool)
        for d in range(D):
            if skel.dof_kind[d] == DofKind.SCALE:
                bones = np.nonzero(skel.joint_scale_dof == d)[0]
                dep[d] = anc[self.kp_joint][:, bones].any(1)
            else:
                dep[d] = anc[self.kp_joint, skel.dof_joint[d]]
        self.dep = self._t(dep.astype(np.float32))
        self.prior, self.smooth = self._t(prior), self._t(smooth)
        self.lower, self.upper = self._t(lower), self._t(upper)
        self.kind = skel.dof_kind

    def _t(self, a):
        a = np.asarray(a, dtype=np.float32)
        if self.xp is np:
            return a
        return self.xp.as_tensor(a, device=self.device)

    def fk(self, dof, bone, kpoff, base):
        """Keypoints [P, K, 3], DOF axes [P, D, 3] and pivots [P, D, 3], joint positions/rotations."""
        xp, skel = self.xp, self.skel
        P = dof.shape[0]
        J = skel.joint_count
        pos = [None] * J
        rot = [None] * J
        axes = [None] * skel.dof_count
        piv = [None] * skel.dof_count
        eye = self._t(np.eye(3))
        for j in range(J):
            par = skel.joint_parent[j]
            start, count = int(skel.joint_dof_start[j]), int(skel.joint_dof_count[j])
            if par < 0:
                r = base
                x = dof[:, 0:3]
                for t in range(3):
                    axes[t] = eye[t].expand(P, 3) if xp is not np else np.broadcast_to(eye[t], (P, 3))
                    piv[t] = x
                start, count = start + 3, count - 3
            else:
                r = rot[par]
                b = bone[:, j]
                sd = skel.joint_scale_dof[j]
                if sd >= 0:
                    b = b * (1.0 + dof[:, sd : sd + 1])
                x = pos[par] + (r @ b[:, :, None])[:, :, 0]
            for d in range(start, start + count):
                ax = self._t(skel.dof_axis[d])
                axes[d] = (r @ ax[:, None])[:, :, 0] if xp is not np else r @ ax
                piv[d] = x
                r = r @ self._rot(skel.dof_axis[d], dof[:, d])
            pos[j], rot[j] = x, r
        for d in np.nonzero(self.kind == DofKind.SCALE)[0]:
            axes[d] = xp.zeros_like(pos[0])
            piv[d] = xp.zeros_like(pos[0])
        P_ = xp.stack(pos, 1)
        R_ = xp.stack(rot, 1)
        kj = self.kp_joint
        kx = P_[:, kj] + (R_[:, kj] @ kpoff[..., None])[..., 0]
        return kx, xp.stack(axes, 1), xp.stack(piv, 1), P_

    def _rot(self, axis, angle):
        if self.xp is np:
            return axis_angle_to_matrix(axis, angle).astype(np.float32)
        xp = self.xp
        k = self._t(np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]))
        s, c = xp.sin(angle)[:, None, None], xp.cos(angle)[:, None, None]
        return self._t(np.eye(3)) + s * k + (1 - c) * (k @ k)

    def cost_and_system(self, dof, pred, obs, w, sigma, smooth_w, cam, bone, kpoff, base, w_limit, build=True):
        xp = self.xp
        kx, axes, piv, jpos = self.fk(dof, bone, kpoff, base)
        z = xp.clip(kx[..., 2], 1e-3, None) if xp is np else xp.clamp(kx[..., 2], min=1e-3)
        fx, fy, cx, cy = cam[:, 0:1], cam[:, 1:2], cam[:, 2:3], cam[:, 3:4]
        u = fx * kx[..., 0] / z + cx
        v = fy * kx[..., 1] / z + cy
        r = xp.stack([u, v], -1) - obs  # [P, K, 2]
        r2 = (r * r).sum(-1)
        s2 = (sigma * sigma)[:, None]
        viol = xp.maximum(dof - self.upper, xp.zeros_like(dof)) + xp.minimum(dof - self.lower, xp.zeros_like(dof))
        delta = dof - pred
        prior = (w_limit * viol * viol + smooth_w[:, None] * self.smooth * delta * delta
                 + self.prior * dof * dof).sum(1)  # fmt: skip
        f = (w * (1 - xp.exp(-r2 / s2))).sum(1) + prior
        if not build:
            return f, None, None
        # dx/dθ for every (DOF, keypoint): a × (x − c) for rotations, a for translations, bone vectors for scales.
        diff = kx[:, None] - piv[:, :, None]  # [P, D, K, 3]
        ax = axes[:, :, None].expand_as(diff) if xp is not np else np.broadcast_to(axes[:, :, None], diff.shape)
        dx = xp.cross(ax, diff, axis=-1) if xp is np else xp.linalg.cross(ax, diff, dim=-1)
        trans = self._t((self.kind == DofKind.TRANSLATION).astype(np.float32))[None, :, None, None]
        dx = trans * ax + (1 - trans) * dx
        for d in np.nonzero(self.kind == DofKind.SCALE)[0]:
            bones = np.nonzero(self.skel.joint_scale_dof == d)[0]
            col = xp.zeros_like(kx)
            for j in bones:
                par = self.skel.joint_parent[j]
                bvec = (jpos[:, j] - jpos[:, par]) / (1.0 + dof[:, d : d + 1])
                on = self._t(self._on_chain(j))[None, :, None]
                col = col + on * bvec[:, None]
            dx[:, d] = col
        dx = dx * self.dep[None, :, :, None]
        ju = xp.stack([fx / z, xp.zeros_like(z), -fx * kx[..., 0] / (z * z)], -1)  # [P, K, 3]
        jv = xp.stack([xp.zeros_like(z), fy / z, -fy * kx[..., 1] / (z * z)], -1)
        Ju = (dx * ju[:, None]).sum(-1)  # [P, D, K]
        Jv = (dx * jv[:, None]).sum(-1)
        omega = w / s2 * xp.exp(-r2 / s2)  # [P, K]
        H = xp.einsum("pdk,pk,pek->pde", Ju, omega, Ju) + xp.einsum("pdk,pk,pek->pde", Jv, omega, Jv)
        g = xp.einsum("pdk,pk->pd", Ju, omega * r[..., 0]) + xp.einsum("pdk,pk->pd", Jv, omega * r[..., 1])
        active_limit = (viol != 0).to(dof.dtype) if xp is not np else (viol != 0).astype(np.float32)
        diag = smooth_w[:, None] * self.smooth + self.prior + w_limit * active_limit
        g = g + smooth_w[:, None] * self.smooth * delta + w_limit * viol + self.prior * dof
        H = H + _diag_embed(xp, diag)
        return f, H, g

    def _on_chain(self, j: int) -> np.ndarray:
        """[K]: keypoint k lies at or below joint j."""
        out = np.zeros(len(self.kp_joint), np.float32)
        for k, kj in enumerate(self.kp_joint):
            a = kj
            while a >= 0:
                if a == j:
                    out[k] = 1.0
                    break
                a = self.skel.joint_parent[a]
        return out

    def solve(self, dof0, pred, obs, w, sigma, smooth_w, cam, bone, kpoff, base, iterations=10, w_limit=1.0,
              lam0=1e-2):  # fmt: skip
        """Projected LM with acceptance, as the kernel. Returns the final DOFs [P, D]."""
        xp = self.xp
        D = dof0.shape[1]
        best = dof0
        lam = xp.full((dof0.shape[0],), lam0, dtype=dof0.dtype) if xp is np else \
            xp.full((dof0.shape[0],), lam0, dtype=dof0.dtype, device=dof0.device)  # fmt: skip
        f_best, H, g = self.cost_and_system(best, pred, obs, w, sigma, smooth_w, cam, bone, kpoff, base, w_limit)
        eye = self._t(np.eye(D))
        cap = self._t(np.where(self.kind == DofKind.TRANSLATION, 0.5, np.where(self.kind == DofKind.SCALE, 0.05, 0.6)))
        for _ in range(iterations):
            A = H + (lam[:, None, None] * _diag_embed(xp, _diag(xp, H)) + 1e-4 * eye[None])
            step = -_solve(xp, A, g)
            step = xp.clip(step, -cap, cap) if xp is np else xp.maximum(xp.minimum(step, cap), -cap)
            cand = best + step
            cand = xp.clip(cand, self.lower, self.upper) if xp is np else \
                xp.maximum(xp.minimum(cand, self.upper), self.lower)  # fmt: skip
            f, Hc, gc = self.cost_and_system(cand, pred, obs, w, sigma, smooth_w, cam, bone, kpoff, base, w_limit)
            acc = f < f_best
            accf = acc[:, None]
            best = xp.where(accf, cand, best)
            f_best = xp.where(acc, f, f_best)
            H = xp.where(acc[:, None, None], Hc, H)
            g = xp.where(accf, gc, g)
            lam = xp.where(acc, xp.maximum(lam * 0.3, lam * 0 + 1e-5), lam * 5.0)
        return best


def _diag_embed(xp, d):
    return np.einsum("pd,de->pde", d, np.eye(d.shape[1], dtype=d.dtype)) if xp is np else xp.diag_embed(d)


def _diag(xp, H):
    return np.diagonal(H, axis1=1, axis2=2) if xp is np else xp.diagonal(H, dim1=1, dim2=2)


def _solve(xp, A, b):
    return np.linalg.solve(A, b[..., None])[..., 0] if xp is np else xp.linalg.solve(A, b)


def base_matrices(quats: np.ndarray) -> np.ndarray:
    return quat_to_matrix(quats).astype(np.float32)
