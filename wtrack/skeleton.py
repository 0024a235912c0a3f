"""Skeletons as data: loading, validation, keypoint layouts and per-object sizing (paper section 4.1).

A skeleton file (JSON, ``"format": "wtrack.skeleton/1"``) lists joints in topological order. Each joint names its
parent, its degrees of freedom and, for every joint but the root, the rest bone from the parent: a direction in the
body frame and a length as a fraction of the object's size (stature for a human). Keypoints of a 2D layout attach to
*sites*: every joint is a site with zero offset, and extra sites are points fixed in a joint's frame (eyes, ears,
toes, heels). See ``docs/SKELETON_FORMAT.md`` for the full format.

Conventions: body frame ``left = +x, up = +y, forward = +z`` (right-handed); lengths in fractions of size in the
file, metres once personalised; limits in degrees in the file, radians in memory.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from .files import load_json
from .kernels.types import DofKind
from .prior import PRIOR_DIR

DOF_TYPES = {"free": 6, "ball": 3, "hinge": 1, "fixed": 0}
"""Degrees of freedom per joint type: free = 3 translations + 3 rotations, ball = 3 rotations, hinge = 1."""

_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
_UNLIMITED = 1.0e4  # radians or metres: "no limit" without infinities in the kernels


@dataclass
class Skeleton:
    """An articulated object's kinematic tree, its sites and its 2D keypoint layouts.

    Array attributes (all NumPy, float64 unless stated):
        joint_parent: parent index per joint, ``-1`` for the root, shape [joint_count], int32.
        bone_fraction: rest offset from the parent joint in the body frame, in fractions of size,
            shape [joint_count, 3] (zero for the root).
        dof_joint: joint owning each degree of freedom, shape [dof_count], int32.
        dof_kind: a :class:`~wtrack.kernels.DofKind` (rotation, translation, segment scale), shape [dof_count], int32.
        dof_axis: unit axis in the joint's parent frame (rotations applied in order), shape [dof_count, 3].
        dof_lower, dof_upper: limits [rad] for rotations, ``±1e4`` when unlimited, shape [dof_count].
        joint_dof_start, joint_dof_count: the contiguous DOF range of each joint, shape [joint_count], int32.
        joint_scale_dof: the scale DOF of the bone ending at each joint, -1 for none, shape [joint_count], int32.
        dof_width: the scale DOFs of widths (scale groups marked ``width``: a length across the body, which trades
            against a turn in depth), shape [dof_count], bool.
        site_joint: joint whose frame carries each site, shape [site_count], int32.
        site_fraction: site offset in that joint's frame, fractions of size, shape [site_count, 3].
    """

    name: str
    path: str
    joint_names: list[str]
    joint_parent: np.ndarray
    joint_dof_type: list[str]
    bone_fraction: np.ndarray
    dof_joint: np.ndarray
    dof_kind: np.ndarray
    dof_axis: np.ndarray
    dof_lower: np.ndarray
    dof_upper: np.ndarray
    dof_names: list[str]
    joint_dof_start: np.ndarray
    joint_dof_count: np.ndarray
    joint_scale_dof: np.ndarray
    dof_width: np.ndarray
    site_names: list[str]
    site_joint: np.ndarray
    site_fraction: np.ndarray
    layouts: dict[str, list[str]]
    size_name: str = "height"
    size_default: float = 1.70
    size_min: float = 0.05
    size_max: float = 10.0
    init: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    tracking: dict = field(default_factory=dict)
    """Suggested tracker settings for this object (``w_pose``, ``w_smooth``); TrackerConfig values override."""
    pose_prior: str = ""
    """Path of the learned pose prior the skeleton file names (``"pose_prior"``, relative to the file), or ""."""

    # ---- sizes -------------------------------------------------------------------------------------------------
    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    @property
    def dof_count(self) -> int:
        return len(self.dof_joint)

    @property
    def site_count(self) -> int:
        return len(self.site_names)

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise KeyError(f"skeleton '{self.name}' has no joint '{name}'") from None

    def site_index(self, name: str) -> int:
        try:
            return self.site_names.index(name)
        except ValueError:
            raise KeyError(f"skeleton '{self.name}' has no site '{name}'") from None

    # ---- layouts -----------------------------------------------------------------------------------------------
    def layout_sites(self, layout: str) -> np.ndarray:
        """Site index of every keypoint of ``layout``, shape [keypoint_count], int32."""
        got = self._layout_site_cache.get(layout)
        if got is None:
            if layout not in self.layouts:
                known = ", ".join(sorted(self.layouts))
                raise ValueError(f"skeleton '{self.name}' has no keypoint layout '{layout}' (known: {known})")
            # Looked up once per layout: sizing a person asks for it (a dense crowd of 128: 350 times a second).
            got = self._layout_site_cache[layout] = np.array([self.site_index(s) for s in self.layouts[layout]],
                                                             dtype=np.int32)  # fmt: skip
        return got.copy()

    @cached_property
    def _layout_site_cache(self) -> dict[str, np.ndarray]:
        return {}

    # ---- personalisation ---------------------------------------------------------------------------------------
    @property
    def joint_dof_total(self) -> int:
        """DOFs of the joints (translations and rotations), without the segment scales that follow them."""
        return int(np.sum(self.dof_kind != DofKind.SCALE))

    def bone_offsets(self, size: float | np.ndarray) -> np.ndarray:
        """Rest bone offsets [m] for objects of the given size(s) [m].

        Args:
            size: a scalar or an array of shape [n].
        Returns:
            shape [joint_count, 3] for a scalar, [n, joint_count, 3] for an array.
        """
        s = np.asarray(size, dtype=np.float64)
        return s[..., None, None] * self.bone_fraction

    def site_offsets(self, size: float | np.ndarray) -> np.ndarray:
        """Site offsets [m] in their joints' frames, shape [site_count, 3] or [n, site_count, 3]."""
        s = np.asarray(size, dtype=np.float64)
        return s[..., None, None] * self.site_fraction

    def rest_joint_positions(self, size: float = 1.0) -> np.ndarray:
        """Joint positions [m] of the rest pose in the body frame, root at the origin, shape [joint_count, 3]."""
        pos = np.zeros((self.joint_count, 3))
        for j in range(1, self.joint_count):
            pos[j] = pos[self.joint_parent[j]] + size * self.bone_fraction[j]
        return pos

    def rest_site_positions(self, size: float = 1.0) -> np.ndarray:
        """Site positions [m] of the rest pose in the body frame, shape [site_count, 3]."""
        return self.rest_joint_positions(size)[self.site_joint] + size * self.site_fraction

    def bone_lengths(self, size: float = 1.0) -> np.ndarray:
        """Length [m] of the bone ending at each joint (0 for the root), shape [joint_count]."""
        return np.linalg.norm(self.bone_offsets(size), axis=-1)

    def forward_kinematics(
        self, dof: np.ndarray, size: float | np.ndarray, root_base: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """NumPy FK (the reference for the Warp kernel, and the synthetic-scene generator).

        Args:
            dof: pose parameters, shape [..., D] (root translation [m] in the camera frame, then rotations [rad]).
            size: object size(s) [m], scalar or shape [...].
            root_base: body→camera rotation quaternions (x, y, z, w), shape [..., 4] or [4].
        Returns:
            joint positions [..., J, 3] and rotation matrices [..., J, 3, 3], camera frame.
        """
        dof = np.asarray(dof, dtype=np.float64)
        batch = dof.shape[:-1]
        size = np.broadcast_to(np.asarray(size, dtype=np.float64), batch)
        base = quat_to_matrix(np.broadcast_to(np.asarray(root_base, dtype=np.float64), batch + (4,)))
        J = self.joint_count
        pos = np.zeros(batch + (J, 3))
        rot = np.zeros(batch + (J, 3, 3))
        # Every DOF's rotation at once (Rodrigues on all axes; translations and scales get unused matrices): the
        # per-joint loop below then only multiplies, which keeps FK cheap enough to run per frame (VMC streaming).
        k, kk = self._dof_cross
        ang = dof[..., :, None, None]
        dof_rot = np.eye(3) + np.sin(ang) * k + (1.0 - np.cos(ang)) * kk
        for j in range(J):
            par = self.joint_parent[j]
            start, count = int(self.joint_dof_start[j]), int(self.joint_dof_count[j])
            if par < 0:
                r = base
                x = dof[..., 0:3]
                start, count = start + 3, count - 3
            else:
                r = rot[..., par, :, :]
                scale = size if self.joint_scale_dof[j] < 0 else size * (1.0 + dof[..., self.joint_scale_dof[j]])
                x = pos[..., par, :] + np.einsum("...ab,b->...a", r, self.bone_fraction[j]) * scale[..., None]
            for d in range(start, start + count):
                r = r @ dof_rot[..., d, :, :]
            pos[..., j, :] = x
            rot[..., j, :, :] = r
        return pos, rot

    def joint_poses(
        self, dof: np.ndarray, size: float | np.ndarray, root_base: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward_kinematics` in a few batched products (one per tree level), for per-frame use (the
        tracker's output filter): joint positions [..., J, 3] and rotation matrices [..., J, 3, 3], camera frame.
        ``dof`` [..., D], ``size`` a scalar or [...], ``root_base`` [..., 4] or [4]."""
        dof = np.asarray(dof, dtype=np.float64)
        batch = dof.shape[:-1]
        rot = self.joint_rotations(dof, root_base)
        size = np.broadcast_to(np.asarray(size, dtype=np.float64), batch)
        sd = self.joint_scale_dof
        scaled = np.concatenate([dof, np.zeros(batch + (1,))], axis=-1)[..., np.where(sd >= 0, sd, self.dof_count)]
        bone = self.bone_fraction * (size[..., None] * (1.0 + scaled))[..., None]  # [..., J, 3]
        pos = np.empty(batch + (self.joint_count, 3))
        pos[..., 0, :] = dof[..., 0:3]
        for idx, par in self._rotation_plan[1]:
            pos[..., idx, :] = pos[..., par, :] + (rot[..., par, :, :] @ bone[..., idx, :, None])[..., 0]
        return pos, rot

    def joint_rotations(self, dof: np.ndarray, root_base: np.ndarray) -> np.ndarray:
        """Joint rotation matrices [..., J, 3, 3] (camera frame) alone: :meth:`forward_kinematics`'s rotations in a
        few batched products (all joints' local rotations at once, then one product per tree level), for per-frame
        use (VMC streaming). ``dof`` [..., D], ``root_base`` [..., 4] or [4]."""
        dof = np.asarray(dof, dtype=np.float64)
        batch = dof.shape[:-1]
        k, kk = self._dof_cross
        ang = dof[..., :, None, None]
        dof_rot = np.eye(3) + np.sin(ang) * k + (1.0 - np.cos(ang)) * kk
        dof_rot = np.concatenate([dof_rot, np.broadcast_to(np.eye(3), batch + (1, 3, 3))], axis=-3)  # [D] = I
        slots, levels = self._rotation_plan
        local = dof_rot[..., slots[:, 0], :, :]
        for c in range(1, slots.shape[1]):
            local = local @ dof_rot[..., slots[:, c], :, :]
        base = quat_to_matrix(np.broadcast_to(np.asarray(root_base, dtype=np.float64), batch + (4,)))
        rot = np.empty(batch + (self.joint_count, 3, 3))
        rot[..., 0, :, :] = base @ local[..., 0, :, :]
        for idx, par in levels:
            rot[..., idx, :, :] = rot[..., par, :, :] @ local[..., idx, :, :]
        return rot

    @cached_property
    def _rotation_plan(self) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
        """For :meth:`joint_rotations`: each joint's rotation DOFs in order, [J, max], padded with D (the identity),
        and the non-root joints grouped by depth as (joints, parents) arrays, shallowest first."""
        rows = []
        for j in range(self.joint_count):
            start, count = int(self.joint_dof_start[j]), int(self.joint_dof_count[j])
            if self.joint_parent[j] < 0:
                start, count = start + 3, count - 3  # the root's translations
            rows.append(list(range(start, start + count)))
        width = max(1, max(len(r) for r in rows))
        slots = np.array([r + [self.dof_count] * (width - len(r)) for r in rows], dtype=np.int64)
        depth = np.zeros(self.joint_count, dtype=np.int64)
        for j in range(1, self.joint_count):
            depth[j] = depth[self.joint_parent[j]] + 1
        levels = []
        for d in range(1, int(depth.max()) + 1):
            idx = np.nonzero(depth == d)[0]
            levels.append((idx, self.joint_parent[idx].astype(np.int64)))
        return slots, levels

    @cached_property
    def _dof_cross(self) -> tuple[np.ndarray, np.ndarray]:
        """Each DOF axis's cross-product matrix K and K², shape [D, 3, 3] each (Rodrigues' terms)."""
        a = self.dof_axis
        z = np.zeros(len(a))
        k = np.stack([z, -a[:, 2], a[:, 1], a[:, 2], z, -a[:, 0], -a[:, 1], a[:, 0], z], axis=-1).reshape(-1, 3, 3)
        return k, k @ k

    def site_positions(self, joint_pos: np.ndarray, joint_rot: np.ndarray, size, sites: np.ndarray) -> np.ndarray:
        """Positions [..., S, 3] of the given site indices from FK results."""
        size = np.asarray(size, dtype=np.float64)
        j = self.site_joint[sites]
        off = self.site_fraction[sites] * size[..., None, None]
        return joint_pos[..., j, :] + np.einsum("...kab,...kb->...ka", joint_rot[..., j, :, :], off)

    def stature(self, size: float | np.ndarray, dof: np.ndarray) -> np.ndarray:
        """The personalised skeleton's vertical extent at rest [m] (a human's stature): ``size`` [m] with the segment
        scales of ``dof`` [..., D] applied. Linear in the scales while they are small, so cheap per frame."""
        grad = self.stature_gradient
        return np.asarray(size) * (1.0 + np.asarray(dof)[..., self.dof_kind == DofKind.SCALE] @ grad)

    @cached_property
    def stature_gradient(self) -> np.ndarray:
        """d(extent)/d(scale) / extent for each scale DOF, [number of scale DOFs], by differences of the rest pose
        (computed once): the relative change of the stature per unit of each segment scale."""
        scales = np.flatnonzero(self.dof_kind == DofKind.SCALE)
        base = np.array([0.0, 0.0, 0.0, 1.0])
        sites = np.arange(self.site_count)

        def extent(dof):
            jp, jr = self.forward_kinematics(dof, 1.0, base)
            y = self.site_positions(jp, jr, 1.0, sites)[:, 1]
            return y.max() - y.min()

        zero = np.zeros(self.dof_count)
        e0 = extent(zero)
        grad = np.zeros(len(scales))
        for i, d in enumerate(scales):
            dof = zero.copy()
            dof[d] = 0.01
            grad[i] = (extent(dof) - e0) / 0.01 / max(e0, 1e-12)
        return grad

    def rest_extent(self) -> float:
        """Vertical extent of the rest pose (sites included) in fractions of size; 1.0 for a human's stature."""
        y = np.concatenate([self.rest_joint_positions()[:, 1], self.rest_site_positions()[:, 1]])
        return float(y.max() - y.min())


# ---- loading and validation --------------------------------------------------------------------------------------
INIT_NESTED = {"depth_segment": 0, "left_right": 2, "upright": 0}
"""The ``init`` entries that are lists of groups (the group size where fixed, 0 for any); the others list names."""


def _fail(path: str, where: str, problem: str) -> ValueError:
    return ValueError(f"{path}: {where}: {problem}")


def _real(v) -> bool:
    """A finite real number — not a boolean (JSON ``true`` is no length), a string or null."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _vec3(path: str, where: str, value, what: str) -> np.ndarray:
    if not (isinstance(value, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)):
        raise _fail(path, where, f"{what} must be 3 numbers, got {value!r:.60}")
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, where, f"{what} must be 3 numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise _fail(path, where, f"{what} must be 3 finite numbers, got {value!r}")
    return v


def load_skeleton(source: str | Path | dict | None = None) -> Skeleton:
    """Load and validate a skeleton.

    Args:
        source: a path to a skeleton JSON file, the name of a shipped skeleton (``"human26"``, ``"hand21"``), an
            already-parsed dict, or ``None`` for the default human skeleton.
    Raises:
        ValueError: naming the file, the joint and the problem, for any malformed skeleton.
    """
    if source is None:
        source = "human26"
    if isinstance(source, dict):
        return _parse(source, "<dict>")
    text_path = Path(source)
    if not text_path.suffix and not text_path.exists():
        shipped = resources.files("wtrack") / "data" / "skeletons" / f"{source}.json"
        if not shipped.is_file():
            known = sorted(p.name[:-5] for p in (resources.files("wtrack") / "data" / "skeletons").iterdir())
            raise ValueError(f"unknown skeleton '{source}' (shipped: {', '.join(known)}; or give a .json path)")
        return _parse(json.loads(shipped.read_text()), f"{source}.json", Path(str(shipped)).parent)
    path = str(text_path)
    doc = load_json(text_path, "skeleton file")
    try:
        return _parse(doc, path, text_path.resolve().parent)
    except ValueError:
        raise
    except (TypeError, KeyError, AttributeError, IndexError, RecursionError) as e:
        # A value of the wrong type somewhere the checks above do not look: still one line naming the file.
        raise ValueError(f"{path}: malformed skeleton file ({type(e).__name__}: {str(e)[:80]})") from None


def _tracking(section, path: str) -> dict:
    if not isinstance(section, dict):
        raise _fail(path, "tracking", "must be an object")
    out = {}
    for key in ("w_pose", "w_smooth"):
        if key in section:
            v = section[key]
            if not _real(v) or not v >= 0:
                raise _fail(path, f"tracking.{key}", f"must be a number >= 0, got {v!r}")
            out[key] = float(v)
    return out


def _pose_prior(value, path: str, folder: Path | None) -> str:
    if value is None or value == "":
        return ""
    if not isinstance(value, str):
        raise _fail(path, "pose_prior", f"must be a file name, got {value!r:.40}")
    p = Path(value) if Path(value).is_absolute() or folder is None else folder / value
    if not p.is_file():
        # A copy of a shipped skeleton file keeps naming a shipped prior: look for it among them by name.
        shipped = PRIOR_DIR / Path(value).name
        if shipped.is_file():
            return str(shipped)
        raise _fail(path, "pose_prior", f"no such file {str(p)!r} (nor a shipped prior of that name)")
    return str(p)


def _parse(doc: dict, path: str, folder: Path | None = None) -> Skeleton:
    if not isinstance(doc, dict):
        raise ValueError(f"{path}: a skeleton file must hold a JSON object")
    joints = doc.get("joints")
    if not isinstance(joints, list) or not joints:
        raise _fail(path, "joints", "must be a non-empty list")

    names: list[str] = []
    for i, j in enumerate(joints):
        if not isinstance(j, dict) or not isinstance(j.get("name"), str) or not j["name"]:
            raise _fail(path, f"joint #{i}", "every joint needs a non-empty string 'name'")
        if j["name"] in names:
            raise _fail(path, f"joint '{j['name']}'", "duplicate joint name")
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_.-]*", j["name"]):
            # BVH names are whitespace-separated tokens and UsdSkel joints are paths: neither takes spaces or '/'.
            raise _fail(path, f"joint {j['name']!r:.40}", "names use letters, digits, '_', '.' and '-' only")
        names.append(j["name"])
    index = {n: i for i, n in enumerate(names)}

    # Parents: unknown names, cycles and order are told apart so the message says which.
    parent_names = [j.get("parent") for j in joints]
    for name, p in zip(names, parent_names, strict=True):
        if p is not None and p not in index:
            raise _fail(path, f"joint '{name}'", f"unknown parent '{p}'")
        if p == name:
            raise _fail(path, f"joint '{name}'", "is its own parent (a cycle)")
    for name in names:
        seen = {name}
        p = parent_names[index[name]]
        while p is not None:
            if p in seen:
                raise _fail(path, f"joint '{name}'", f"its parent chain has a cycle through '{p}'")
            seen.add(p)
            p = parent_names[index[p]]
    roots = [n for n, p in zip(names, parent_names, strict=True) if p is None]
    if len(roots) != 1 or parent_names[0] is not None:
        raise _fail(path, "joints", f"exactly one root, listed first, is required (roots: {roots})")
    for i, (name, p) in enumerate(zip(names, parent_names, strict=True)):
        if p is not None and index[p] >= i:
            raise _fail(path, f"joint '{name}'", f"parent '{p}' is listed after its child (joints must be topological)")

    parent = np.array([-1 if p is None else index[p] for p in parent_names], dtype=np.int32)
    bone = np.zeros((len(names), 3))
    dof_joint, dof_kind, dof_axis, dof_lo, dof_hi, dof_names = [], [], [], [], [], []
    dof_start = np.zeros(len(names), dtype=np.int32)
    dof_count = np.zeros(len(names), dtype=np.int32)
    dof_types: list[str] = []
    for i, j in enumerate(joints):
        name = j["name"]
        where = f"joint '{name}'"
        dtype = j.get("dof", "fixed")
        if dtype not in DOF_TYPES:
            raise _fail(path, where, f"unknown DOF type '{dtype}' (known: {', '.join(DOF_TYPES)})")
        if i == 0 and dtype != "free":
            raise _fail(path, where, "the root must have DOF type 'free'")
        if i > 0 and dtype == "free":
            raise _fail(path, where, "only the root may have DOF type 'free'")
        dof_types.append(dtype)
        if i > 0:
            if "length" not in j or "direction" not in j:
                raise _fail(path, where, "needs 'direction' and 'length' (fraction of size)")
            length = j["length"]
            if not _real(length):
                raise _fail(path, where, f"length must be a finite number, got {length!r:.40}")
            if length < 0:
                raise _fail(path, where, f"negative length {length}")
            d = _vec3(path, where, j["direction"], "direction")
            n = np.linalg.norm(d)
            if n < 1e-9 and length > 0:
                raise _fail(path, where, "direction is zero")
            bone[i] = d / n * length if n > 0 else 0.0

        axes: list[tuple[int, np.ndarray, str]] = []  # (kind, axis, label)
        if dtype == "free":
            for a in "xyz":
                axes.append((DofKind.TRANSLATION, np.array(_AXES[a]), f"t{a}"))
        if dtype in ("free", "ball"):
            order = j.get("axes", "xyz")
            if not isinstance(order, str) or sorted(order) != ["x", "y", "z"]:
                raise _fail(path, where, f"'axes' must be a permutation of 'xyz', got {order!r}")
            for a in order:
                axes.append((DofKind.ROTATION, np.array(_AXES[a]), f"r{a}"))
        elif dtype == "hinge":
            ax = _vec3(path, where, j.get("axis", [1, 0, 0]), "axis")
            if np.linalg.norm(ax) < 1e-9:
                raise _fail(path, where, "hinge axis is zero")
            axes.append((DofKind.ROTATION, ax / np.linalg.norm(ax), "r"))

        rot_count = sum(1 for k, _, _ in axes if k == DofKind.ROTATION)
        limits = j.get("limits_deg", [None] * rot_count)
        if not isinstance(limits, list) or len(limits) != rot_count:
            raise _fail(path, where, f"'limits_deg' needs {rot_count} entries ([min, max] or null), got {limits!r}")
        dof_start[i] = len(dof_joint)
        r = 0
        for kind, ax, label in axes:
            lo, hi = -_UNLIMITED, _UNLIMITED
            if kind == DofKind.ROTATION:
                lim = limits[r]
                r += 1
                if lim is not None:
                    if not (isinstance(lim, list) and len(lim) == 2 and all(_real(v) for v in lim)):
                        raise _fail(path, where, f"a limit must be [min, max] finite degrees or null, got {lim!r:.60}")
                    if lim[0] > lim[1]:
                        raise _fail(path, where, f"limit min {lim[0]} > max {lim[1]} on axis {label}")
                    lo, hi = np.deg2rad(lim[0]), np.deg2rad(lim[1])
            dof_joint.append(i)
            dof_kind.append(kind)
            dof_axis.append(ax)
            dof_lo.append(lo)
            dof_hi.append(hi)
            dof_names.append(f"{name}.{label}")
        dof_count[i] = len(dof_joint) - dof_start[i]

    joint_scale = np.full(len(names), -1, dtype=np.int32)
    widths = set()
    groups = doc.get("scale_groups", [])
    if not isinstance(groups, list):
        raise _fail(path, "scale_groups", "must be a list of {name, joints, range}")
    for g in groups:
        if not isinstance(g, dict) or not isinstance(g.get("name"), str):
            raise _fail(path, "scale_groups", f"each group needs a 'name', got {g!r}")
        where = f"scale group '{g['name']}'"
        rng = g.get("range", 0.15)
        if not _real(rng) or not 0 <= rng < 1:
            raise _fail(path, where, f"range must be a fraction in [0, 1), got {rng!r}")
        d = len(dof_joint)
        for jn in g.get("joints", []):
            if jn not in index:
                raise _fail(path, where, f"unknown joint '{jn}'")
            if index[jn] == 0:
                raise _fail(path, where, "the root has no bone to scale")
            if joint_scale[index[jn]] >= 0:
                raise _fail(path, where, f"joint '{jn}' is already in another scale group")
            joint_scale[index[jn]] = d
        if not g.get("joints"):
            raise _fail(path, where, "lists no joints")
        if not isinstance(g.get("width", False), bool):
            raise _fail(path, where, f"width must be true or false, got {g['width']!r}")
        if g.get("width", False):
            widths.add(d)
        dof_joint.append(index[g["joints"][0]])
        dof_kind.append(DofKind.SCALE)
        dof_axis.append(np.zeros(3))
        dof_lo.append(-float(rng))
        dof_hi.append(float(rng))
        dof_names.append(f"scale.{g['name']}")

    site_names = list(names)
    site_joint = list(range(len(names)))
    site_frac = [np.zeros(3) for _ in names]
    for k, s in enumerate(doc.get("sites", [])):
        if not isinstance(s, dict) or not isinstance(s.get("name"), str):
            raise _fail(path, f"site #{k}", "needs a string 'name'")
        where = f"site '{s['name']}'"
        if s["name"] in site_names:
            raise _fail(path, where, "duplicate site name (joints are sites already)")
        if s.get("joint") not in index:
            raise _fail(path, where, f"unknown joint '{s.get('joint')}'")
        site_names.append(s["name"])
        site_joint.append(index[s["joint"]])
        site_frac.append(_vec3(path, where, s.get("offset", [0, 0, 0]), "offset"))

    layouts = doc.get("layouts", {})
    if not isinstance(layouts, dict):
        raise _fail(path, "layouts", "must be an object mapping layout names to lists of site names")
    for lname, kps in layouts.items():
        if not isinstance(kps, list) or not kps:
            raise _fail(path, f"layout '{lname}'", "must be a non-empty list of site names")
        for kp in kps:
            if kp not in site_names:
                raise _fail(path, f"layout '{lname}'", f"keypoint '{kp}' is not a joint or site of this skeleton")

    init = doc.get("init", {})
    if not isinstance(init, dict):
        raise _fail(path, "init", "must be an object of keypoint groups")
    for key, groups in init.items():
        if not isinstance(groups, list):
            raise _fail(path, f"init.{key}", f"must be a list, got {groups!r:.40}")
        nested = INIT_NESTED.get(key)
        if nested is not None:  # a list of groups: [upper, lower], [[left, right], ...], [[...], ...]
            bad = [g for g in groups if not isinstance(g, list) or not g or (nested and len(g) != nested)]
            if bad or (key == "depth_segment" and len(groups) != 2):
                want = {
                    "depth_segment": "two lists of names [upper end, lower end]",
                    "left_right": "a list of [left, right] name pairs",
                }.get(key, "a list of lists of names")
                raise _fail(path, f"init.{key}", f"must be {want}, got {groups!r:.60}")
        flat = [g for grp in groups for g in (grp if isinstance(grp, list) else [grp])]
        for s in flat:
            if s not in site_names:
                raise _fail(path, f"init.{key}", f"'{s}' is not a joint or site of this skeleton")

    size = doc.get("size", {})
    if not isinstance(size, dict):
        raise _fail(path, "size", "must be an object {name, default, min, max}")
    for key in ("default", "min", "max"):
        if key in size and not (_real(size[key]) and size[key] > 0):
            raise _fail(path, f"size.{key}", f"must be a finite number > 0 [m], got {size[key]!r:.40}")
    size_default = float(size.get("default", 1.0))
    size_min = float(size.get("min", 0.05 * size_default))
    size_max = float(size.get("max", 10.0 * size_default))
    if not size_min <= size_default <= size_max:
        raise _fail(path, "size", f"needs min <= default <= max, got {size_min:g}, {size_default:g}, {size_max:g}")
    return Skeleton(
        name=str(doc.get("name", Path(path).stem)),
        path=path,
        joint_names=names,
        joint_parent=parent,
        joint_dof_type=dof_types,
        bone_fraction=bone,
        dof_joint=np.array(dof_joint, dtype=np.int32),
        dof_kind=np.array(dof_kind, dtype=np.int32),
        dof_axis=np.array(dof_axis, dtype=np.float64).reshape(-1, 3),
        dof_lower=np.array(dof_lo),
        dof_upper=np.array(dof_hi),
        dof_names=dof_names,
        joint_dof_start=dof_start,
        joint_dof_count=dof_count,
        joint_scale_dof=joint_scale,
        dof_width=np.isin(np.arange(len(dof_joint)), sorted(widths)),
        site_names=site_names,
        site_joint=np.array(site_joint, dtype=np.int32),
        site_fraction=np.array(site_frac).reshape(-1, 3),
        layouts={k: list(v) for k, v in layouts.items()},
        size_name=str(size.get("name", "size")),
        size_default=size_default,
        size_min=size_min,
        size_max=size_max,
        init=init,
        sources=doc.get("sources", {}),
        tracking=_tracking(doc.get("tracking", {}), path),
        pose_prior=_pose_prior(doc.get("pose_prior"), path, folder),
    )


def axis_angle_to_matrix(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] about one unit ``axis`` [3] by ``angle`` [...] radians (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    ang = np.asarray(angle, dtype=np.float64)[..., None, None]
    return np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * (k @ k)


def _quat_matrix_map() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The rotation matrix of a unit quaternion (x, y, z, w) as a linear map of its nine pairwise products:
    (first, second factor's component [9], W [9, 9], c [9]) with ``m.flat = (q[I] * q[J]) @ W + c``."""
    pairs = ["xx", "yy", "zz", "xy", "xz", "yz", "xw", "yw", "zw"]
    at = {p: k for k, p in enumerate(pairs)}
    comp = "xyzw"
    W, c = np.zeros((9, 9)), np.zeros(9)
    # Row-major entries: 1 - 2(yy + zz), 2(xy - zw), 2(xz + yw); 2(xy + zw), 1 - 2(xx + zz), 2(yz - xw);
    # 2(xz - yw), 2(yz + xw), 1 - 2(xx + yy).
    terms = [("-yy", "-zz"), ("xy", "-zw"), ("xz", "yw"), ("xy", "zw"), ("-xx", "-zz"), ("yz", "-xw"),
             ("xz", "-yw"), ("yz", "xw"), ("-xx", "-yy")]  # fmt: skip
    for e, entry in enumerate(terms):
        for t in entry:
            W[at[t.lstrip("-")], e] = -2.0 if t.startswith("-") else 2.0
    c[[0, 4, 8]] = 1.0
    return np.array([comp.index(p[0]) for p in pairs]), np.array([comp.index(p[1]) for p in pairs]), W, c


_QI, _QJ, _QW, _QC = _quat_matrix_map()


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] in (x, y, z, w) order."""
    q = np.asarray(q, dtype=np.float64)
    # One product and one matrix product: a frame's joints in a few microseconds (live output converts every frame).
    m = (q[..., _QI] * q[..., _QJ]) @ _QW + _QC
    return m.reshape(q.shape[:-1] + (3, 3))


def _shepperd_forms() -> tuple[np.ndarray, np.ndarray]:
    """Shepperd's four candidate (unnormalised) quaternions (x, y, z, w) of a rotation matrix as one linear map of
    its nine entries plus a constant: (W [16, 9], c [16]), candidate i's components at rows 4i..4i+3."""
    W, c = np.zeros((4, 4, 9)), np.zeros((4, 4))
    e = lambda r, k: 3 * r + k  # noqa: E731  (the index of m[r, k] among the nine)
    # Candidate 0 (trace largest): (m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22).
    W[0, 0, [e(2, 1), e(1, 2)]] = 1, -1
    W[0, 1, [e(0, 2), e(2, 0)]] = 1, -1
    W[0, 2, [e(1, 0), e(0, 1)]] = 1, -1
    W[0, 3, [e(0, 0), e(1, 1), e(2, 2)]], c[0, 3] = 1, 1
    # Candidate 1 (m00 largest): (1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12).
    W[1, 0, [e(0, 0), e(1, 1), e(2, 2)]], c[1, 0] = (1, -1, -1), 1
    W[1, 1, [e(0, 1), e(1, 0)]] = 1
    W[1, 2, [e(0, 2), e(2, 0)]] = 1
    W[1, 3, [e(2, 1), e(1, 2)]] = 1, -1
    # Candidate 2 (m11 largest): (m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20).
    W[2, 0, [e(0, 1), e(1, 0)]] = 1
    W[2, 1, [e(0, 0), e(1, 1), e(2, 2)]], c[2, 1] = (-1, 1, -1), 1
    W[2, 2, [e(1, 2), e(2, 1)]] = 1
    W[2, 3, [e(0, 2), e(2, 0)]] = 1, -1
    # Candidate 3 (m22 largest): (m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01).
    W[3, 0, [e(0, 2), e(2, 0)]] = 1
    W[3, 1, [e(1, 2), e(2, 1)]] = 1
    W[3, 2, [e(0, 0), e(1, 1), e(2, 2)]], c[3, 2] = (-1, -1, 1), 1
    W[3, 3, [e(1, 0), e(0, 1)]] = 1, -1
    return W.reshape(16, 9), c.reshape(16)


_SHEPPERD_W, _SHEPPERD_C = _shepperd_forms()


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w ≥ 0, of rotation matrices [..., 3, 3] (Shepperd's method, vectorised as one
    matrix product for the four candidate forms: a frame's few dozen bones in tens of microseconds)."""
    m = np.asarray(m, dtype=np.float64)
    flat = m.reshape(m.shape[:-2] + (9,))
    cand = (flat @ _SHEPPERD_W.T + _SHEPPERD_C).reshape(m.shape[:-2] + (4, 4))
    # Each form is well conditioned where its diagonal term (trace, m00, m11, m22) is the largest.
    diag = flat[..., [0, 4, 8]]
    pick = np.argmax(np.concatenate([diag.sum(-1, keepdims=True), diag], -1), axis=-1).reshape(-1)
    q = cand.reshape(-1, 4, 4)[np.arange(pick.size), pick].reshape(cand.shape[:-2] + (4,))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)
