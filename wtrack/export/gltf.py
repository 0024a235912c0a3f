"""glTF 2.0 binary (GLB) export: one skinned skeleton per track, animated at the input's frame rate, and the camera.

glTF's conventions: metres, right-handed, Y up. The export world (Z up, :meth:`Recording.stage_transform`) maps
as (x, y, z) → (x, z, −y). Per track:

- a node hierarchy ``Person_<id>`` → ``<id>:pelvis`` → ... (the skeleton's joints; each joint frame's +Y points
  at its first child, as in the USD export, so viewers that draw bones along +Y put each tip on the child joint);
- a skinned mesh ``Person_<id>_bones`` (a thin box per bone, rigidly bound to the bone's parent joint) so that the
  skeleton is visible in any viewer, with ``inverseBindMatrices`` of the personalised rest pose standing;
- one animation ``Person_<id>`` with LINEAR rotation (every joint) and translation (the root) channels sampled at
  the track's frames (time = (frame − first frame of the recording) / fps), and a STEP scale channel on the root
  that is 0 where the track is not shown: before its first and after its last frame, while lost (extrapolated)
  and while dormant — glTF has no visibility, so the skeleton collapses to a point and vanishes.

The asset's ``extras`` hold the timeline and the skeleton (``wtrack_fps``, ``wtrack_first_frame``,
``wtrack_skeleton``, ``wtrack_joint_names``, ``wtrack_joint_parents``): ``wtrack view`` reads such files back.

A ``Camera`` node carries the tracker's camera (perspective, vertical field of view and aspect ratio from the
intrinsics; principal-point offsets have no place in glTF and are dropped). Written with pygltflib.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..record import Recording, Track
from .common import atomic_path
from .usd import _rest_world, _track_world, bone_orientations, local_transforms

GLTF_FROM_WORLD = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
"""Export world (Z up) → glTF (Y up): (x, y, z) → (x, z, −y), a proper rotation."""

BONE_WIDTH_M = 0.03
"""Edge of the square cross-section of each bone's box [m]."""

# glTF component types and targets.
FLOAT, UNSIGNED_SHORT = 5126, 5123
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class _Buffer:
    """The GLB's binary chunk, built as accessors are added (each view 4-byte aligned)."""

    def __init__(self, gltf) -> None:
        self.gltf, self.data = gltf, bytearray()

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None, minmax: bool = False,
            normalized: bool = False) -> int:  # fmt: skip
        import pygltflib as g

        arr = np.ascontiguousarray(array)
        while len(self.data) % 4:
            self.data.append(0)
        view = g.BufferView(buffer=0, byteOffset=len(self.data), byteLength=arr.nbytes, target=target)
        self.data += arr.tobytes()
        self.gltf.bufferViews.append(view)
        count = arr.shape[0]
        acc = g.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=count, type=kind,
                         normalized=normalized or None)  # fmt: skip
        if minmax:
            flat = arr.reshape(count, -1)
            acc.min, acc.max = flat.min(0).tolist(), flat.max(0).tolist()
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _quats(rot: np.ndarray) -> np.ndarray:
    """[..., 3, 3] → unit quaternions (x, y, z, w) [..., 4] float32, sign-continuous along the first axis."""
    q = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat().reshape(rot.shape[:-2] + (4,))
    # Neighbouring keys on the same hemisphere: LINEAR interpolation (nlerp/slerp) takes the short way.
    for k in range(1, q.shape[0]):
        flip = np.sum(q[k] * q[k - 1], axis=-1) < 0
        q[k][flip] *= -1
    q = q.astype(np.float32)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _matrix(rot: np.ndarray, pos: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, pos
    return m


def _bone_boxes(rest_pos: np.ndarray, parent: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A box per bone in the bind pose: positions [V, 3], joint index per vertex [V] (the bone's parent joint) and
    triangle indices [T·3]."""
    verts, joints, faces = [], [], []
    h = BONE_WIDTH_M / 2
    for j in range(1, len(parent)):
        a, b = rest_pos[parent[j]], rest_pos[j]
        d = b - a
        length = float(np.linalg.norm(d))
        if length < 1e-6:
            continue
        d /= length
        u = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        base = len(verts)
        for end in (a, b):
            for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append(end + h * (su * u + sv * v))
                joints.append(parent[j])
        quads = ((0, 1, 2, 3), (4, 7, 6, 5), (0, 4, 5, 1), (1, 5, 6, 2), (2, 6, 7, 3), (3, 7, 4, 0))
        for q in quads:
            faces += [base + q[0], base + q[1], base + q[2], base + q[0], base + q[2], base + q[3]]
    return np.array(verts, np.float32), np.array(joints), np.array(faces, np.uint16)


def _visibility_keys(recording: Recording, track: Track) -> tuple[np.ndarray, np.ndarray]:
    """STEP keys (times [s], scale 0/1) of a track over the recording: 1 on its tracked frames, else 0."""
    shown = dict(zip(track.frames, track.tracked.tolist(), strict=True))
    first = recording.frame_range[0]
    times, values, last = [], [], None
    for f in sorted(set(recording.frame_indices) | set(track.frames)):
        v = 1.0 if shown.get(f, False) else 0.0
        if v != last:
            times.append((f - first) / recording.fps)
            values.append(v)
            last = v
    return np.array(times, np.float32), np.array(values, np.float32)


def to_gltf(recording: Recording, path: str | Path, *, camera: bool = True) -> Path:
    """Write ``recording`` as a GLB file (binary glTF 2.0) at ``path`` (``.glb``), atomically. See the module."""
    import pygltflib as g

    p = Path(path)
    if p.suffix.lower() != ".glb":
        raise ValueError(f"{p}: glTF output needs a .glb extension (binary glTF)")
    skel = recording.skeleton
    orient = bone_orientations(skel)
    first = recording.frame_range[0]
    G = GLTF_FROM_WORLD
    # The timeline in the asset's extras, so that wtrack (the viewer) can map key times back to input frames.
    gl = g.GLTF2(asset=g.Asset(version="2.0", generator="wtrack", extras={
        "wtrack_fps": recording.fps, "wtrack_first_frame": int(first), "wtrack_skeleton": skel.name,
        "wtrack_joint_names": list(skel.joint_names), "wtrack_joint_parents": [int(p) for p in skel.joint_parent]}),
        scene=0)  # fmt: skip
    gl.scenes.append(g.Scene(name="wtrack", nodes=[]))
    buf = _Buffer(gl)
    roots = gl.scenes[0].nodes
    material = len(gl.materials)
    gl.materials.append(g.Material(name="bones", pbrMetallicRoughness=g.PbrMetallicRoughness(
        baseColorFactor=[0.9, 0.35, 0.2, 1.0], metallicFactor=0.0, roughnessFactor=0.8)))  # fmt: skip
    for track in sorted(recording.tracks.values(), key=lambda t: t.id):
        # Animated joint transforms in glTF's axes, parent-relative.
        wrot, wpos = _track_world(recording, track, orient)
        wrot, wpos = np.einsum("ab,fjbc->fjac", G, wrot), wpos @ G.T
        lrot, ltr = local_transforms(skel, wrot, wpos)
        # The personalised rest pose standing: the skin's bind pose and the nodes' rest transforms.
        rest_rot, rest_pos = _rest_world(skel, track.size, orient, np.asarray(track.dof[-1]))
        rest_rot, rest_pos = np.einsum("ab,jbc->jac", G, rest_rot), rest_pos @ G.T
        r_lrot, r_ltr = local_transforms(skel, rest_rot, rest_pos)
        r_q = _quats(r_lrot[None])[0]
        group = len(gl.nodes)
        gl.nodes.append(
            g.Node(
                name=f"Person_{track.id}",
                extras={"wtrack_track_id": int(track.id), "wtrack_height_m": recording.stature(track)},
            )
        )
        joint_nodes = []
        for j, name in enumerate(skel.joint_names):
            joint_nodes.append(len(gl.nodes))
            gl.nodes.append(g.Node(name=f"{track.id}:{name}", rotation=r_q[j].tolist(),
                                   translation=r_ltr[j].astype(np.float32).tolist()))  # fmt: skip
        for j in range(skel.joint_count):
            par = skel.joint_parent[j]
            owner = gl.nodes[group] if par < 0 else gl.nodes[joint_nodes[par]]
            owner.children.append(joint_nodes[j])
        roots.append(group)
        # The skinned mesh: a box per bone, bound to the bone's parent joint.
        verts, vjoint, faces = _bone_boxes(rest_pos, skel.joint_parent)
        jw = np.zeros((len(verts), 4), np.uint16)
        jw[:, 0] = vjoint
        weights = np.zeros((len(verts), 4), np.float32)
        weights[:, 0] = 1.0
        ibm = np.stack([np.linalg.inv(_matrix(r, t)).T for r, t in zip(rest_rot, rest_pos, strict=True)])
        prim = g.Primitive(
            attributes=g.Attributes(POSITION=buf.add(verts, "VEC3", FLOAT, ARRAY_BUFFER, minmax=True),
                                    JOINTS_0=buf.add(jw, "VEC4", UNSIGNED_SHORT, ARRAY_BUFFER),
                                    WEIGHTS_0=buf.add(weights, "VEC4", FLOAT, ARRAY_BUFFER)),
            indices=buf.add(faces, "SCALAR", UNSIGNED_SHORT, ELEMENT_ARRAY_BUFFER), material=material,
        )  # fmt: skip
        gl.meshes.append(g.Mesh(name=f"Person_{track.id}_bones", primitives=[prim]))
        gl.skins.append(g.Skin(name=f"Person_{track.id}", joints=joint_nodes, skeleton=joint_nodes[0],
                               inverseBindMatrices=buf.add(ibm.astype(np.float32), "MAT4", FLOAT)))  # fmt: skip
        roots.append(len(gl.nodes))
        gl.nodes.append(g.Node(name=f"Person_{track.id}_bones", mesh=len(gl.meshes) - 1, skin=len(gl.skins) - 1))
        # The animation: rotations of every joint, the root's translation, the root's visibility (scale).
        times = buf.add(((np.asarray(track.frames) - first) / recording.fps).astype(np.float32)[:, None], "SCALAR",
                        FLOAT, minmax=True)  # fmt: skip
        quats = _quats(lrot)
        anim = g.Animation(name=f"Person_{track.id}")
        for j in range(skel.joint_count):
            _channel(anim, joint_nodes[j], "rotation", times, buf.add(quats[:, j], "VEC4", FLOAT))
        _channel(anim, joint_nodes[0], "translation", times, buf.add(ltr[:, 0].astype(np.float32), "VEC3", FLOAT))
        vt, vv = _visibility_keys(recording, track)
        scale = np.repeat(vv[:, None], 3, axis=1).astype(np.float32)
        _channel(anim, joint_nodes[0], "scale", buf.add(vt[:, None], "SCALAR", FLOAT, minmax=True),
                 buf.add(scale, "VEC3", FLOAT), "STEP")  # fmt: skip
        gl.animations.append(anim)
    if camera:
        roots.append(_camera(gl, recording))
    gl.buffers.append(g.Buffer(byteLength=len(buf.data)))
    gl.set_binary_blob(bytes(buf.data))
    with atomic_path(p) as tmp:
        gl.save_binary(str(tmp))
    return p


def _channel(anim, node: int, target: str, inp: int, out: int, interpolation: str = "LINEAR") -> None:
    """Add a sampler (input times and output values accessors) and its channel to ``anim``."""
    import pygltflib as g

    anim.samplers.append(g.AnimationSampler(input=inp, output=out, interpolation=interpolation))
    anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                            target=g.AnimationChannelTarget(node=node, path=target)))  # fmt: skip


def _camera(gl, recording: Recording) -> int:
    """Add the tracker's camera as a node; returns its index."""
    import pygltflib as g

    cam = recording.camera
    A, b = recording.stage_transform()
    width = cam.width or int(round(2 * cam.cx))
    height = cam.height or int(round(2 * cam.cy))
    yfov = 2.0 * np.arctan(height / (2.0 * cam.fy))
    aspect = (width / cam.fx) / (height / cam.fy)
    gl.cameras.append(g.Camera(type="perspective", name="Camera", perspective=g.Perspective(
        yfov=float(yfov), aspectRatio=float(aspect), znear=0.05, zfar=1000.0)))  # fmt: skip
    # OpenCV camera (x right, y down, looking +z) → glTF camera (x right, y up, looking −z), in glTF's world.
    rot = GLTF_FROM_WORLD @ A @ np.diag([1.0, -1.0, -1.0])
    q = Rotation.from_matrix(rot).as_quat()
    gl.nodes.append(g.Node(name="Camera", camera=len(gl.cameras) - 1, rotation=q.tolist(),
                           translation=(GLTF_FROM_WORLD @ b).tolist(),
                           extras={"wtrack_image_size": [int(width), int(height)]}))  # fmt: skip
    return len(gl.nodes) - 1


def read_gltf_tracks(path: str | Path) -> dict:
    """A GLB written by :func:`to_gltf`, read back as world joint positions (the export world, Z up).

    Returns a dict: ``fps``, ``first_frame``, ``joint_names``, ``joint_parents``, ``camera`` (``centre`` [3] and
    ``rotation`` [3, 3] camera→world, OpenCV axes, ``yfov``, ``aspect``, ``image_size``) and ``tracks``: per id
    ``frames`` [F], ``joints`` [F, J, 3] m and ``shown`` [F] bool (the visibility keys), ``height``.

    Raises:
        ValueError: naming the file when it is not a GLB, or not one wtrack wrote.
    """
    import pygltflib as g

    p = Path(path)
    try:
        gl = g.GLTF2().load_binary(str(p))
        blob = gl.binary_blob()
    except Exception as e:  # noqa: BLE001 (pygltflib raises many kinds on a broken file)
        raise ValueError(f"{p}: not a readable GLB file ({type(e).__name__})") from None
    extras = (gl.asset.extras or {}) if gl.asset else {}
    if not {"wtrack_fps", "wtrack_first_frame", "wtrack_joint_names"} <= set(extras) or blob is None:
        raise ValueError(f"{p}: not a GLB written by wtrack (the viewer reads wtrack's own glTF; use its result JSON)")

    def accessor(index: int) -> np.ndarray:
        acc = gl.accessors[index]
        view = gl.bufferViews[acc.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
        start = view.byteOffset + (acc.byteOffset or 0)
        return np.frombuffer(blob, np.float32, acc.count * width, start).reshape(acc.count, width).astype(np.float64)

    fps, first = float(extras["wtrack_fps"]), int(extras["wtrack_first_frame"])
    names = list(extras["wtrack_joint_names"])
    parents = np.asarray(extras["wtrack_joint_parents"], dtype=np.int64)
    by_name = {n.name: i for i, n in enumerate(gl.nodes)}
    to_world = GLTF_FROM_WORLD.T
    tracks = {}
    for anim in gl.animations:
        tid = int(anim.name.split("_", 1)[1])
        keys = {}
        for ch in anim.channels:
            s = anim.samplers[ch.sampler]
            keys[(ch.target.node, ch.target.path)] = (accessor(s.input).ravel(), accessor(s.output))
        nodes = [by_name[f"{tid}:{n}"] for n in names]
        times, _ = keys[(nodes[0], "rotation")]
        F, J = len(times), len(names)
        rot = np.empty((F, J, 3, 3))
        pos = np.empty((F, J, 3))
        for j, node in enumerate(nodes):
            local_r = Rotation.from_quat(keys[(node, "rotation")][1]).as_matrix()
            if j == 0:
                rot[:, 0], pos[:, 0] = local_r, keys[(node, "translation")][1]
            else:
                t = np.asarray(gl.nodes[node].translation, dtype=np.float64)
                rot[:, j] = rot[:, parents[j]] @ local_r
                pos[:, j] = pos[:, parents[j]] + rot[:, parents[j]] @ t
        vt, vv = keys[(nodes[0], "scale")]
        shown = vv[np.searchsorted(vt, times + 1e-6, side="right") - 1, 0] > 0.5
        group = gl.nodes[by_name[f"Person_{tid}"]]
        tracks[tid] = {"frames": np.round(times * fps).astype(np.int64) + first, "joints": pos @ to_world.T,
                       "shown": shown, "height": (group.extras or {}).get("wtrack_height_m")}  # fmt: skip
    cam = None
    if "Camera" in by_name:
        node = gl.nodes[by_name["Camera"]]
        persp = gl.cameras[node.camera].perspective
        rot_gl = Rotation.from_quat(node.rotation).as_matrix()
        cam = {"centre": to_world @ np.asarray(node.translation),
               "rotation": to_world @ rot_gl @ np.diag([1.0, -1, -1]), "yfov": persp.yfov,
               "aspect": persp.aspectRatio, "image_size": (node.extras or {}).get("wtrack_image_size")}  # fmt: skip
    return {"fps": fps, "first_frame": first, "joint_names": names, "joint_parents": parents.tolist(),
            "camera": cam, "tracks": tracks}  # fmt: skip
