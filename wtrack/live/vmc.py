"""VMC protocol output (OSC over UDP): each tracked person's root and humanoid bone rotations, every frame.

VMC (https://protocol.vmc.info) is what VSeeFace, EVMC4U/VMC4U (Unity), Warudo and Blender add-ons (VMC4B) read.
Per frame and person wtrack sends one OSC bundle to ``host:port + slot``:

- ``/VMC/Ext/OK 1`` (the avatar is loaded and tracked), ``/VMC/Ext/T <seconds>`` (input frame number / fps),
- ``/VMC/Ext/Root/Pos "root" 0 0 0  0 0 0 1`` (the avatar's root stays at the origin),
- ``/VMC/Ext/Bone/Pos <name> px py pz  qx qy qz qw`` per humanoid bone (:data:`HUMANOID_BONES`): ``Hips`` with its
  position in the world, the others with their local rest offset; rotations local to the parent bone.

Conventions (Unity's, as VMC uses them): metres, left-handed, Y up; a bone's rotation is relative to a T-pose in
which every bone's rotation is the identity (VRM's normalised humanoid), arms out sideways, palms down. The tracked
world (Z up, :func:`wtrack.record.stage_transform`) maps to Unity as (x, y, z) → (x, z, y); the skeleton's body
frame (left = +x, up = +y, forward = +z) maps as (x, y, z) → (−x, y, z). wtrack's rest pose has the arms hanging
down, so each arm bone's rotation is composed with the fixed rotation from the T-pose arm to the hanging one.

Several people: each track takes the lowest free *slot* when it first appears and keeps it while it is reported;
slot k goes to ``port + k`` (one receiver per avatar), up to ``people`` slots (tracks beyond wait for a free one).
Sending never blocks tracking: the bundles go out on a non-blocking UDP socket from the tracking loop itself (no
thread: a sender thread cost more in handing the interpreter lock back and forth than the sending does); a datagram
the socket cannot take at once (a full buffer, an unreachable port) is dropped and counted in
:attr:`VMCSender.dropped`.
"""

from __future__ import annotations

import functools
import socket
import time

import numpy as np
from pythonosc.osc_bundle_builder import IMMEDIATELY
from pythonosc.parsing import osc_types
from scipy.spatial.transform import Rotation

from ..record import stage_transform
from ..skeleton import Skeleton, matrix_to_quat, quat_to_matrix
from ..types import PersonState

HUMANOID_BONES = {
    "pelvis": "Hips", "spine": "Spine", "chest": "Chest", "neck": "Neck", "head": "Head",
    "l_clavicle": "LeftShoulder", "l_shoulder": "LeftUpperArm", "l_elbow": "LeftLowerArm", "l_wrist": "LeftHand",
    "r_clavicle": "RightShoulder", "r_shoulder": "RightUpperArm", "r_elbow": "RightLowerArm", "r_wrist": "RightHand",
    "l_hip": "LeftUpperLeg", "l_knee": "LeftLowerLeg", "l_ankle": "LeftFoot", "l_toe": "LeftToes",
    "r_hip": "RightUpperLeg", "r_knee": "RightLowerLeg", "r_ankle": "RightFoot", "r_toe": "RightToes",
}  # fmt: skip
"""Skeleton joint → Unity ``HumanBodyBones`` name (the VMC bone names). The joint's rotation moves the bone that
starts at it (``l_shoulder`` turns the upper arm). ``head_top``, the hands' and toes' end points are not bones."""

T_POSE_DIRECTION = {"l_shoulder": (1, 0, 0), "l_elbow": (1, 0, 0), "l_wrist": (1, 0, 0),
                    "r_shoulder": (-1, 0, 0), "r_elbow": (-1, 0, 0), "r_wrist": (-1, 0, 0)}  # fmt: skip
"""Body-frame direction of the bone starting at each arm joint in the T-pose (the others point as at rest)."""

WORLD_TO_UNITY = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]])
BODY_TO_UNITY = np.diag([-1.0, 1.0, 1.0])
DEFAULT_PORT = 39539
"""The port VMC receivers listen on by default (VSeeFace, EVMC4U)."""


def _between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation matrix taking unit vector ``a`` to unit vector ``b``."""
    a, b = np.asarray(a, float) / np.linalg.norm(a), np.asarray(b, float) / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * axis / np.linalg.norm(axis)).as_matrix()
    return Rotation.from_rotvec(v / np.linalg.norm(v) * np.arctan2(np.linalg.norm(v), c)).as_matrix()


class HumanoidMap:
    """How a skeleton's joints become VMC bones: which joints, their parents, T-pose corrections and rest offsets.

    Args:
        skeleton: a humanoid skeleton naming every joint of :data:`HUMANOID_BONES` (the shipped ``human26``).
    Raises:
        ValueError: the skeleton is not humanoid.
    """

    def __init__(self, skeleton: Skeleton) -> None:
        missing = [n for n in HUMANOID_BONES if n not in skeleton.joint_names]
        if missing:
            raise ValueError(f"--vmc: skeleton {skeleton.name!r} is not humanoid (no joint {', '.join(missing[:4])}); "
                             "VMC streams human skeletons only")  # fmt: skip
        self.skeleton = skeleton
        self.joints = np.array([skeleton.joint_index(n) for n in HUMANOID_BONES])
        self.names = list(HUMANOID_BONES.values())
        where = {int(j): k for k, j in enumerate(self.joints)}
        self.parent = np.array([where.get(int(skeleton.joint_parent[j]), -1) for j in self.joints])
        if (self.parent[1:] < 0).any():
            raise ValueError(f"--vmc: skeleton {skeleton.name!r}: a humanoid bone's parent is not a humanoid bone")
        offsets = skeleton.bone_offsets(1.0)
        children = {int(p): j for j, p in reversed(list(enumerate(skeleton.joint_parent))) if p >= 0}
        # C_j: the rotation from the T-pose bone to the rest bone (body frame), so that Q = W·C is identity-based.
        self.t_pose = np.stack([np.eye(3)] * len(self.joints))
        for k, name in enumerate(HUMANOID_BONES):
            if name in T_POSE_DIRECTION:
                rest = offsets[children[int(self.joints[k])]]
                self.t_pose[k] = _between(np.asarray(T_POSE_DIRECTION[name], float), rest)
        self._offset_fraction = offsets[self.joints]

    def unity_rotations(self, world_rot: np.ndarray) -> np.ndarray:
        """T-pose-relative world rotations in Unity's axes, [..., B, 3, 3], from the skeleton's world joint
        rotations [..., J, 3, 3] (body → world, Z up)."""
        # P·W·C·M with P, M axis permutations/flips: done as index and sign operations, not matrix products.
        q = world_rot[..., self.joints, :, :] @ self.t_pose
        q = q[..., [0, 2, 1], :]  # WORLD_TO_UNITY on the left: swap rows y and z
        q[..., :, 0] *= -1.0  # BODY_TO_UNITY on the right: negate column x
        return q

    def local_rotations(self, unity_world: np.ndarray) -> np.ndarray:
        """Rotations local to the parent bone, [..., B, 3, 3] (the Hips' is its world rotation)."""
        local = unity_world.copy()
        par = self.parent[1:]
        local[..., 1:, :, :] = np.swapaxes(unity_world[..., par, :, :], -1, -2) @ unity_world[..., 1:, :, :]
        return local

    def local_offsets(self, size: float) -> np.ndarray:
        """Each bone's rest position in its parent's T-pose frame [m], Unity axes, [B, 3] (the Hips' is unused)."""
        off = self._offset_fraction * size
        par = np.maximum(self.parent, 0)
        # A child's offset seen from the parent's T-pose frame: C_parent^T · rest offset.
        local = np.einsum("kba,kb->ka", self.t_pose[par], off)
        return local @ BODY_TO_UNITY.T


@functools.lru_cache(maxsize=256)
def _head(address: str, types: str, name: str | None = None) -> bytes:
    """A message's constant part: address, type tags and (for bones) the bone's name, as python-osc encodes them."""
    out = osc_types.write_string(address) + osc_types.write_string("," + types)
    return out + (osc_types.write_string(name) if name is not None else b"")


def _message(head: bytes, floats) -> bytes:
    return head + b"".join(osc_types.write_float(float(v)) for v in floats)


def bundle(names: list[str], local_rot: np.ndarray, local_pos: np.ndarray, hips: np.ndarray, t: float) -> bytes:
    """One person's VMC frame as an OSC bundle's bytes (see the module's docstring for the messages).

    The bytes are those python-osc's ``OscBundleBuilder`` makes of the same messages (a test checks it), put
    together from python-osc's own encoders: the builder parses every message and bundle back after building it,
    which cost three quarters of the time (0.6 ms per person, over the streaming budget).
    """
    return _bundle(names, matrix_to_quat(local_rot), local_pos, hips, t)


def _bundle(names: list[str], quats: np.ndarray, local_pos: np.ndarray, hips: np.ndarray, t: float) -> bytes:
    """:func:`bundle` from the bones' quaternions (x, y, z, w), [B, 4]: the bundle's constant bytes (a template per
    bone list) with the frame's floats written into their places as big-endian float32, as OSC has them."""
    template, t_at, bone_at = _template(tuple(names))
    floats = np.concatenate([local_pos, quats], axis=1)
    floats[0, :3] = hips
    buf = template.copy()
    buf[t_at : t_at + 4] = np.array([t], dtype=">f4").view(np.uint8)
    buf[bone_at] = floats.astype(">f4").view(np.uint8).reshape(len(names), 28)
    return buf.tobytes()


@functools.lru_cache(maxsize=8)
def _template(names: tuple[str, ...]) -> tuple[np.ndarray, int, np.ndarray]:
    """A bundle of ``names``' bones with zero floats (uint8), where the time's float starts, and each bone's 28
    float bytes' positions [B, 28] — the messages as python-osc encodes them."""
    msgs = [
        _head("/VMC/Ext/OK", "i") + osc_types.write_int(1),
        _message(_head("/VMC/Ext/T", "f"), (0.0,)),
        _message(_head("/VMC/Ext/Root/Pos", "sfffffff", "root"), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)),
    ]
    heads = [_head("/VMC/Ext/Bone/Pos", "sfffffff", name) for name in names]
    msgs += [h + bytes(28) for h in heads]
    out = b"#bundle\x00" + osc_types.write_date(IMMEDIATELY)
    t_at, bone_at = 0, []
    for k, m in enumerate(msgs):
        out += osc_types.write_int(len(m))
        if k == 1:
            t_at = len(out) + len(m) - 4
        if k >= 3:
            bone_at.append(len(out) + len(heads[k - 3]))
        out += m
    at = np.array(bone_at)[:, None] + np.arange(28)[None]
    return np.frombuffer(out, np.uint8).copy(), t_at, at


class VMCSender:
    """Streams tracked people to VMC receivers (see the module's docstring).

    Args:
        skeleton: the tracker's (humanoid) skeleton.
        fps: the input's frame rate (``/VMC/Ext/T`` is the frame number / fps).
        host, port: where slot 0 goes; slot k goes to ``port + k``.
        people: how many slots (avatars), ≥ 1.
    """

    def __init__(self, skeleton: Skeleton, fps: float, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *,
                 people: int = 4) -> None:  # fmt: skip
        if not 1 <= people <= 64:
            raise ValueError(f"--vmc-people: expected 1 to 64 avatars, got {people}")
        if not 0 < port <= 65535 - (people - 1):
            raise ValueError(f"--vmc: port {port} (+{people - 1} for the other avatars) is outside 1-65535")
        try:
            self.address = socket.getaddrinfo(host, port, socket.AF_UNSPEC, socket.SOCK_DGRAM)[0]
        except socket.gaierror as e:
            raise ValueError(f"--vmc: unknown host {host!r}: {e.strerror}") from None
        self.map = HumanoidMap(skeleton)
        self.skeleton, self.fps, self.host, self.port, self.people = skeleton, float(fps), host, port, people
        self.slots: dict[int, int] = {}  # track id -> slot
        self.sent = 0
        self.dropped = 0
        """Person-frames not sent: the socket could not take them at once."""
        self.latency_ms: list[float] = []
        """Per frame sent: frame read → bundles sent [ms] (the last 1000)."""
        self._sock = socket.socket(self.address[0], socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._target = tuple(self.address[4][2:])  # IPv6 flow info and scope after (host, port)
        self._offsets: dict[float, np.ndarray] = {}  # size -> local rest offsets

    label, unit = "VMC", "person-frames"
    """How the end-of-run summary names this output and what ``sent`` counts."""

    def assign(self, states: list[PersonState]) -> list[tuple[int, PersonState]]:
        """(slot, state) of the reported people that hold a slot; slots of tracks no longer reported are freed."""
        present = {s.id for s in states}
        for tid in [t for t in self.slots if t not in present]:
            del self.slots[tid]
        out = []
        for s in states:
            if s.id not in self.slots:
                free = sorted(set(range(self.people)) - set(self.slots.values()))
                if not free:
                    continue
                self.slots[s.id] = free[0]
            out.append((self.slots[s.id], s))
        return out

    def frame(self, states: list[PersonState], camera) -> list[tuple[int, np.ndarray, np.ndarray, float]]:
        """Per slotted person: (slot, local rotations [B, 3, 3], hips position [3] m Unity axes, size m)."""
        # Slots follow every reported track (a briefly lost one keeps its avatar); only fitted frames are sent.
        slotted = [(k, s) for k, s in self.assign(states) if s.status.value != "lost"]
        if not slotted:
            return []
        A, b = stage_transform(camera)
        dof = np.stack([s.dof for _, s in slotted])
        if all(s.joint_quats is not None for _, s in slotted):
            # The solve's own joint orientations: no FK here.
            rot = quat_to_matrix(np.stack([s.joint_quats for _, s in slotted]))
        else:  # all people in one batched FK (rotations only; the hips' position is the root translation)
            rot = self.skeleton.joint_rotations(dof, np.stack([s.root_base for _, s in slotted]))
        world = A @ rot
        hips = (dof[:, :3] @ A.T + b) @ WORLD_TO_UNITY.T
        local = self.map.local_rotations(self.map.unity_rotations(world))
        return [(slot, local[i], hips[i], float(s.size)) for i, (slot, s) in enumerate(slotted)]

    def send(self, frame_index: int, states: list[PersonState], camera, t_read: float | None = None) -> None:
        """Send one frame's bundles (never blocks; nothing once closed).

        Args:
            frame_index: the input's frame number; states: the tracker's output; camera: the tracker's camera;
            t_read: when the frame was read (``time.time()``), for the latency figure.
        """
        if self._sock.fileno() < 0:
            return
        people = self.frame(states, camera)
        if not people:
            return
        t = frame_index / self.fps
        host = self.address[4][0]
        # Every person's quaternions in one call (scipy's overhead is per call, not per rotation).
        quats = matrix_to_quat(np.stack([p[1] for p in people]))
        for (slot, _, hips, size), q in zip(people, quats, strict=True):
            offsets = self._offsets.get(size)
            if offsets is None:
                offsets = self._offsets[size] = self.map.local_offsets(size)
                if len(self._offsets) > 256:  # sizes settle per track; keep the cache small
                    self._offsets.pop(next(iter(self._offsets)))
            data = _bundle(self.map.names, q, offsets, hips, t)
            try:
                self._sock.sendto(data, (host, self.port + slot) + self._target)
                self.sent += 1
            except OSError:  # a full socket buffer, or a port with no receiver (ICMP): drop, never block
                self.dropped += 1
        self.latency_ms.append((time.time() - (t_read if t_read is not None else time.time())) * 1e3)
        del self.latency_ms[:-1000]

    def close(self) -> None:
        """Close the socket (further frames are ignored)."""
        self._sock.close()
