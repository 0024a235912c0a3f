"""``wtrack eval``: tracker configurations side by side on mocap scenes; a Markdown table and JSON.

wtrack eval [--quick] [--out DIR] [--noise low,realistic] [--scenes walk,salsa,...]
"""

from __future__ import annotations

import json
import os
import shutil
import tarfile
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..calibration import calibrate
from ..camera import DEFAULT_FOV_DEG, Camera
from ..config import TrackerConfig
from ..errors import UsageError
from ..offline import ObservationLog, OfflineSettings, refine
from ..prior.train import HELD_OUT
from ..roles import LayoutRoles
from ..skeleton import load_skeleton
from ..synth import EVAL_JOINTS
from ..tracker import Tracker
from .metrics import SequenceScorer
from .mocap import load_clip
from .scenes import NoiseModel, Placement, render, scene_camera

MOCAP = "data/mocap"
CONFIGS = {
    "default": lambda: TrackerConfig(),
    "default, no smoothness": lambda: TrackerConfig(w_smooth=0.0),
    # The defaults before the learned pose prior and the start hypotheses (a pull toward the rest pose alone): the
    # gain's baseline.
    "old defaults": lambda: TrackerConfig(pose_prior="none", pose_hypotheses=False),
    "paper": lambda: TrackerConfig.paper(),
    "paper, default skeleton": lambda: TrackerConfig.paper(adapt_size=False),
    "paper, no root localisation": lambda: TrackerConfig.paper(localize_root=False),
}


@dataclass
class SceneSpec:
    name: str
    description: str
    frames: int
    build: object  # callable(shared: Path, frames: int) -> (placements, camera)


def _clip(shared: Path, rel: str):
    return load_clip(shared / MOCAP / rel)


def _held_out_clip(shared: Path, stem: str):
    """A clip of ``cmu_train.tar.xz`` that the pose prior was not trained on (``wtrack.prior.train.HELD_OUT``),
    unpacked once into the temporary folder."""
    if stem not in HELD_OUT:
        raise ValueError(f"{stem} is in the pose prior's training set: evaluating on it would flatter the prior")
    archive = shared / MOCAP / "cmu_train.tar.xz"
    folder = Path(tempfile.gettempdir()) / f"wtrack-cmu_train-{int(archive.stat().st_mtime)}"
    path = folder / f"{stem}.bvh"
    if not path.is_file():
        folder.mkdir(parents=True, exist_ok=True)
        with tarfile.open(archive) as tar:
            member = tar.getmember(f"cmu_train/{stem}.bvh")
            tmp = folder / f".{stem}.{os.getpid()}.part"
            with tar.extractfile(member) as src, open(tmp, "wb") as dst:
                shutil.copyfileobj(src, dst)
            os.replace(tmp, path)  # whole or absent: another process may be unpacking the same clip
    return load_clip(path)


def _lateral(clip, direction: float, depth: float, x_mid: float, frames: int, start: int = 0) -> Placement:
    """Place a walking clip so that it travels along ±x (direction = ±1) at ``depth``, mid-way at ``x_mid``."""
    root = clip.joints[:, 0, :2]
    n = min(clip.frames, frames)
    travel = root[n - 1] - root[0]
    heading = np.arctan2(travel[1], travel[0]) if np.linalg.norm(travel) > 0.2 else 0.0
    yaw = (0.0 if direction > 0 else np.pi) - heading
    c, s = np.cos(yaw), np.sin(yaw)
    mid = np.array([[c, -s], [s, c]]) @ root[n // 2]
    return Placement(clip, yaw=yaw, shift=(x_mid - mid[0], depth - mid[1]), start=start)


def _static(clip, depth: float, x: float, facing: float, start: int = 0, loop: bool = True) -> Placement:
    """Place a clip (dance, kick...) centred at (x, depth), its first-frame facing turned by ``facing``."""
    root = clip.joints[:, 0, :2].mean(0)
    c, s = np.cos(facing), np.sin(facing)
    mid = np.array([[c, -s], [s, c]]) @ root
    return Placement(clip, yaw=facing, shift=(x - mid[0], depth - mid[1]), start=start, loop=loop)


def _scene_walk(shared, frames):
    clip = _clip(shared, "bandai_namco_ccbync/dataset-2_walk_normal_001.bvh")
    return [_lateral(clip, 1, 5.5, 0.0, frames)], scene_camera(1.6, 8.0, fov_deg=50.0)


def _scene_salsa(shared, frames):
    a = _clip(shared, "cmu_salsa_pairs_60_61/60_01_scaled.bvh")
    b = _clip(shared, "cmu_salsa_pairs_60_61/61_01_scaled.bvh")
    centre = 0.5 * (a.joints[:, 0, :2].mean(0) + b.joints[:, 0, :2].mean(0))
    yaw = 0.6
    c, s = np.cos(yaw), np.sin(yaw)
    mid = np.array([[c, -s], [s, c]]) @ centre
    shift = (0.0 - mid[0], 4.5 - mid[1])
    return [Placement(a, yaw, shift, clip_start=60), Placement(b, yaw, shift, clip_start=60)], scene_camera(
        1.4, 6.0, fov_deg=70.0
    )


WALKS = [
    "bandai_namco_ccbync/dataset-1_walk_normal_001.bvh",
    "bandai_namco_ccbync/dataset-2_walk_normal_001.bvh",
    "bandai_namco_ccbync/dataset-2_walk_elderly_001.bvh",
    "cmu_bvh11_subject131/scaled_131_03.bvh",
    "bandai_namco_ccbync/dataset-1_walk-left_normal_001.bvh",
    "bandai_namco_ccbync/dataset-1_run_tired_001.bvh",
    "cmu_bvh11_subject131/scaled_131_01.bvh",
    "bandai_namco_ccbync/dataset-1_walk-right_normal_001.bvh",
]


def _scene_cross4(shared, frames):
    ps = [_lateral(_clip(shared, WALKS[i]), (-1) ** i, d, 0.0, frames) for i, d in enumerate((4.0, 5.3, 6.6, 8.0))]
    return ps, scene_camera(1.8, 10.0, fov_deg=75.0, dist=[-0.08, 0.01, 0.0, 0.0, 0.0])


def _scene_enter6(shared, frames):
    ps = []
    for i in range(6):
        clip = _clip(shared, WALKS[i])
        start = 25 * i
        p = _lateral(clip, (-1) ** i, 4.5 + 0.8 * i, 0.0, clip.frames, start=start)
        ps.append(p)
    return ps, scene_camera(1.5, 6.0, fov_deg=55.0)


def _scene_crowd8(shared, frames):
    ps = [
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_dance-short_normal_001.bvh"), 4.2, -1.2, -1.4),
        _static(_clip(shared, "cmu_TMoCo/05_06.bvh"), 5.0, 1.3, 2.0),
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_kick_normal_001.bvh"), 6.5, -2.2, -1.0),
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_punch_normal_001.bvh"), 7.0, 2.4, 2.5),
        _lateral(_clip(shared, WALKS[1]), 1, 5.8, 0.0, frames),
        _lateral(_clip(shared, WALKS[2]), -1, 8.0, 0.0, frames),
        _static(_clip(shared, "cmu_bvh11_subject131/scaled_131_02.bvh"), 9.0, 0.0, -1.6),
        _lateral(_clip(shared, WALKS[3]), -1, 3.6, 0.5, frames),
    ]
    return ps, scene_camera(2.0, 12.0, fov_deg=80.0)


def _away(clip, x: float, depth: float, frames: int, toward: bool = False) -> Placement:
    """Place a walking clip so that it walks straight away from the camera (or toward it), starting at (x, depth)."""
    root = clip.joints[:, 0, :2]
    n = min(clip.frames, frames)
    travel = root[n - 1] - root[0]
    heading = np.arctan2(travel[1], travel[0]) if np.linalg.norm(travel) > 0.2 else 0.0
    yaw = (-np.pi / 2 if toward else np.pi / 2) - heading
    c, s = np.cos(yaw), np.sin(yaw)
    first = np.array([[c, -s], [s, c]]) @ root[0]
    return Placement(clip, yaw=yaw, shift=(x - first[0], depth - first[1]))


def _scene_poses(shared, frames):
    """Poses far from standing: a kick, a punch and two dances (Bandai, CMU 05_06), facing different ways."""
    ps = [
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_kick_normal_001.bvh"), 4.5, -1.3, 0.3),
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_punch_normal_001.bvh"), 5.0, 1.3, -2.6),
        _static(_clip(shared, "bandai_namco_ccbync/dataset-1_dance-short_normal_001.bvh"), 6.5, 0.0, 1.2),
        _static(_clip(shared, "cmu_TMoCo/05_06.bvh"), 7.5, 2.6, -0.7),
    ]
    return ps, scene_camera(1.5, 7.0, fov_deg=65.0)


def _scene_hop(shared, frames):
    """Start, hop and stop (CMU 131_03) beside a person who starts, walks and stands still (131_01)."""
    ps = [_lateral(_clip(shared, "cmu_bvh11_subject131/scaled_131_03.bvh"), 1, 4.8, 0.0, frames),
          _lateral(_clip(shared, "cmu_bvh11_subject131/scaled_131_01.bvh"), -1, 6.5, 0.5, frames)]  # fmt: skip
    return ps, scene_camera(1.6, 8.0, fov_deg=50.0)


def _scene_behind(shared, frames):
    """People seen from behind and from the front: walking away from the camera, toward it, and turning."""
    ps = [
        _away(_clip(shared, WALKS[0]), -1.0, 3.0, frames),
        _away(_clip(shared, WALKS[3]), 1.2, 10.0, frames, toward=True),
        _static(_clip(shared, "bandai_namco_ccbync/dataset-2_walk-turn-left_normal_001.bvh"), 7.0, 0.0, 0.0),
    ]
    return ps, scene_camera(1.7, 9.0, fov_deg=70.0)


def _scene_occlude(shared, frames):
    """A person walking behind another who kicks in place: the far one is hidden for part of the crossing."""
    ps = [_static(_clip(shared, "bandai_namco_ccbync/dataset-1_kick_normal_001.bvh"), 4.0, 0.0, 0.5),
          _lateral(_clip(shared, WALKS[2]), 1, 6.5, 0.0, frames)]  # fmt: skip
    return ps, scene_camera(1.6, 8.0)


def _scene_return(shared, frames):
    """A walker unseen for 3 s in mid-crossing (behind a wall, or out of view and back), beside a person standing."""
    walker = _lateral(_clip(shared, WALKS[1]), 1, 5.5, 0.0, frames)
    walker.hidden = (80, 170)
    return [walker, _static(_clip(shared, "cmu_bvh11_subject131/scaled_131_02.bvh"), 7.5, 2.0, -1.6)], scene_camera(
        1.6, 8.0
    )


def _scene_hide(shared, frames):
    """A slow walker passing 9 m away behind a person standing 3.6 m from the camera (who sways the same way):
    undetected while mostly hidden, partly occluded before and after."""
    ps = [_static(_clip(shared, "cmu_bvh11_subject131/scaled_131_02.bvh"), 3.6, 0.3, -1.6),
          _lateral(_clip(shared, WALKS[2]), -1, 9.0, 1.65, frames)]  # fmt: skip
    # A camera below head height (as a phone held at the chest): a nearer person can hide a farther one's head.
    return ps, scene_camera(1.2, 4.0)


def _scene_leave(shared, frames):
    """A walker leaving the view on the right and, 3 s later, walking back in from there (one person, two
    placements), beside a person standing."""
    clip = _clip(shared, WALKS[0])  # 195 frames, 1.24 m/s
    out = _lateral(clip, 1, 5.0, 2.0, clip.frames)  # x = 2.0 m at clip frame 97: out of view by about frame 130
    out.stop = 140
    back = _lateral(clip, -1, 5.0, -0.2, clip.frames, start=215)  # from x ≈ 3.8 m (out of view), walking left
    back.person = 0
    return [out, back, _static(_clip(shared, "cmu_bvh11_subject131/scaled_131_02.bvh"), 7.5, -1.5, -1.6)], (
        scene_camera(1.6, 8.0))  # fmt: skip


def _scene_samedepth(shared, frames):
    """Two people crossing in opposite directions at nearly the same depth (6.0 and 6.4 m): one hides the other
    for a moment and their projected sizes are alike."""
    ps = [_lateral(_clip(shared, WALKS[0]), 1, 6.0, 0.2, frames),
          _lateral(_clip(shared, WALKS[1]), -1, 6.4, -0.2, frames)]  # fmt: skip
    return ps, scene_camera(1.6, 8.0)


def _scene_squat(shared, frames):
    """Squats and bending over (CMU 13_29, held out of the prior) beside a sit-down and stand-up (14_31)."""
    ps = [_static(_held_out_clip(shared, "13_29"), 4.5, -0.9, 0.4, loop=False),
          _static(_held_out_clip(shared, "14_31"), 5.5, 1.0, -0.5, loop=False)]  # fmt: skip
    ps[0].clip_start = 930  # the squats and bends at the end of the clip
    ps[1].clip_start = 30
    return ps, scene_camera(1.5, 8.0, fov_deg=55.0)


def _scene_athletic(shared, frames):
    """A kick, a jump, a raised-leg dance and a dribble-and-shoot (CMU 10_03, 13_41, 05_05, 06_14, held out)."""
    ps = [
        _static(_held_out_clip(shared, "10_03"), 4.5, -1.6, 0.9),
        _static(_held_out_clip(shared, "13_41"), 5.5, 1.4, -0.4),
        _static(_held_out_clip(shared, "05_05"), 7.0, -0.2, 2.2),
        _static(_held_out_clip(shared, "06_14"), 8.0, 2.6, -2.0),
    ]
    return ps, scene_camera(1.6, 8.0, fov_deg=75.0)


# The scenes' lenses span 50-80° of horizontal field of view (occlude, return, hide, leave and samedepth keep 60°,
# the field of view the tracker assumes when told nothing): a run told only the image size must find the focal
# length, not inherit it.
SCENES = {
    "walk": SceneSpec("walk", "one person walking across (Bandai walk)", 240, _scene_walk),
    "salsa": SceneSpec("salsa", "the two-person CMU salsa couple 60_01/61_01", 300, _scene_salsa),
    "cross4": SceneSpec("cross4", "4 people crossing in front of each other, lens distortion", 200, _scene_cross4),
    "enter6": SceneSpec("enter6", "6 people entering and leaving at different times", 300, _scene_enter6),
    "crowd8": SceneSpec("crowd8", "8 people: dance, kick, punch, walks", 240, _scene_crowd8),
    "poses": SceneSpec("poses", "4 people far from standing: kick, punch, two dances", 240, _scene_poses),
    "hop": SceneSpec("hop", "a hop and a start-walk-stop with standing still (CMU 131)", 240, _scene_hop),
    "behind": SceneSpec("behind", "walking away from the camera, toward it, and turning", 240, _scene_behind),
    "occlude": SceneSpec("occlude", "a walker hidden behind a kicking person while passing", 240, _scene_occlude),
    "return": SceneSpec("return", "a walker unseen for 3 s in mid-crossing, then back", 240, _scene_return),
    "squat": SceneSpec("squat", "squats and bends beside a sit-down and stand-up (held-out CMU)", 210, _scene_squat),
    "athletic": SceneSpec(
        "athletic", "kick, jump, raised-leg dance, dribble and shot (held-out CMU)", 240, _scene_athletic
    ),  # fmt: skip
    "hide": SceneSpec("hide", "a walker hidden on and off for 5 s behind a nearer person", 240, _scene_hide),
    "leave": SceneSpec("leave", "a walker leaving the view and walking back in 3 s later", 330, _scene_leave),
    "samedepth": SceneSpec("samedepth", "two people crossing at nearly the same depth", 240, _scene_samedepth),
}


CAMERA_INFO = ("full", "intrinsics", "size", "intrinsics-scale", "size-scale", "intrinsics-nocal")
"""What the tracker is told of the scene's camera: everything; the intrinsics only (the floor is self-calibrated);
the image size only (a 60° field of view is assumed and the focal length estimated where observable); the
intrinsics without self-calibration (everyone the default size, the camera frame as world: the baseline)."""


def scene_camera_as_given(camera: Camera, info: str) -> tuple[Camera, bool]:
    """The scene's camera reduced to what ``info`` says is known, and whether the focal length is to be estimated."""
    if info == "full":
        return camera, False
    if info.startswith("intrinsics"):
        return Camera(camera.fx, camera.fy, camera.cx, camera.cy, camera.width, camera.height, dist=camera.dist), False
    return Camera.from_fov(camera.width, camera.height, DEFAULT_FOV_DEG, dist=camera.dist), True


def evaluate(scene, cfg: TrackerConfig, device: str | None = None, camera_info: str = "full",
             offline: bool | OfflineSettings = False) -> dict:  # fmt: skip
    """Track a rendered scene with ``cfg`` and score it. Without the full camera, the floor (and the focal length)
    are self-calibrated from the whole scene first, as ``wtrack track`` does for keypoint input.

    ``offline``: also refine the tracks over the whole sequence (:mod:`wtrack.offline`) and score that; the
    result's ``"offline"`` entry holds its metrics (``ms_per_frame`` there is the refinement's own time)."""
    skel = load_skeleton()
    camera, estimate_focal = scene_camera_as_given(scene.camera, camera_info)
    calib = {}
    if camera_info == "intrinsics-nocal":
        cfg = cfg.replace(self_calibrate=False)
    elif camera_info != "full":
        if camera_info.endswith("-scale"):
            # The scale one camera cannot see, told: the scene's people's mean stature (what a user filming a
            # children's team would give), so that what is left is what self-calibration can observe.
            cfg = cfg.replace(population_height=float(np.mean(list(scene.sizes.values()))))
        roles = LayoutRoles.build(skel, scene.layout)
        est = calibrate(scene.frames, camera, roles, cfg.mean_size(skel), estimate_focal=estimate_focal,
                        with_uncertainty=False)  # fmt: skip
        if est is not None:
            true = scene.camera
            up = true.R[:, 2]
            calib = {"cam_height_err_pct": (est.camera_height / true.center_world[2] - 1) * 100,
                     "pitch_err_deg": est.pitch_deg - float(np.degrees(np.arcsin(-up[2]))),
                     "focal_err_pct": (est.focal / true.fx - 1) * 100}  # fmt: skip
            camera = est.camera(camera)
        cfg = cfg.replace(self_calibrate=False)
    tr = Tracker(camera, cfg.replace(fps=scene.fps), layout=scene.layout, device=device)
    ji = [skel.joint_index(n) for n in EVAL_JOINTS]
    scorer = SequenceScorer(joints=ji, bones=[(int(skel.joint_parent[j]), j) for j in ji if j > 0 and
                                              int(skel.joint_parent[j]) in ji], sizes=scene.sizes)  # fmt: skip
    if offline:
        tr.observation_log = ObservationLog()
    t = time.perf_counter()
    states = []
    for f, det in enumerate(scene.frames):
        states.append(tr.update(det))
        scorer.add(f, scene.truth_joints[f], scene.truth_ids[f], scene.fully_visible[f], states[-1])
    out = scorer.summary()
    out["ms_per_frame"] = (time.perf_counter() - t) / max(len(scene.frames), 1) * 1e3
    out.update(calib)
    if offline:
        t = time.perf_counter()
        settings = offline if isinstance(offline, OfflineSettings) else None
        refined = refine(tr, states, tr.observation_log, settings)
        off = SequenceScorer(joints=scorer.joints, bones=scorer.bones, sizes=scene.sizes)
        for f, st in enumerate(refined):
            off.add(f, scene.truth_joints[f], scene.truth_ids[f], scene.fully_visible[f], st)
        out["offline"] = off.summary() | calib
        out["offline"]["ms_per_frame"] = (time.perf_counter() - t) / max(len(scene.frames), 1) * 1e3
    return out


def seed_of(scene: str, noise: str, k: int = 0) -> int:
    """The detector-noise seed of a scene at a noise level, realisation ``k`` (0: the evaluation's first and, with
    one seed, only one). Stable across runs (Python's hash() of strings is not)."""
    return zlib.crc32((f"{scene}/{noise}" if k == 0 else f"{scene}/{noise}/{k}").encode())


def run_eval(shared: Path, *, scenes: list[str], noises: list[str], configs: list[str], frames: int | None = None,
             progress: bool = True, device: str | None = None, cameras: tuple[str, ...] = ("full",),
             offline: bool = False, seeds: int = 1) -> list[dict]:  # fmt: skip
    """One row per scene × noise × seed × configuration × camera information (and offline beside each)."""
    rows = []
    for sname in scenes:
        spec = SCENES[sname]
        n = frames or spec.frames
        placements, camera = spec.build(shared, n)
        for noise in noises:
            for k in range(seeds):
                scene = render(sname, placements, n, camera, NoiseModel.named(noise), seed=seed_of(sname, noise, k))
                for cname, cam in ((c, m) for c in configs for m in cameras):
                    t = time.perf_counter()
                    res = evaluate(scene, CONFIGS[cname](), device, cam, offline=offline)
                    results = [(cname, res)]
                    if "offline" in res:
                        results.append((f"{cname}, offline", res.pop("offline")))
                    for label, r in results:
                        r.update(scene=sname, noise=noise, config=label, frames=n, people=len(placements),
                                 camera=cam, seed=k)  # fmt: skip
                        rows.append(r)
                        if progress:
                            print(f"  {sname:7s} {noise:9s} {label:28s} {cam:10s} "
                                  + (f"seed {k} " if seeds > 1 else "")
                                  + f"MPJPE {r.get('mpjpe_mm', float('nan')):6.1f} mm  "
                                  f"PA {r.get('pa_mpjpe_mm', float('nan')):5.1f}  "
                                  f"acc {r.get('accel_mm_per_frame2', float('nan')):5.1f}  "
                                  f"cov {r['coverage'] * 100:5.1f}%  "
                                  f"sw {r['id_switches']}  ({time.perf_counter() - t:.1f} s)", flush=True)  # fmt: skip
    return rows


_GROUP = ("scene", "noise", "config", "camera")
_SUMMED = ("id_switches", "tracks", "persons", "person_frames")


def combine_seeds(rows: list[dict]) -> list[dict]:
    """Rows of the same scene, noise, configuration and camera information (several noise seeds) as one: numbers
    averaged over the seeds (identity switches, tracks and person-frames summed), ``seeds`` their count."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k, "full") for k in _GROUP), []).append(r)
    out = []
    for members in groups.values():
        c = {k: v for k, v in members[0].items() if not isinstance(v, (int, float)) or isinstance(v, bool)}
        for k, v in members[0].items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                vals = [m[k] for m in members if m.get(k) is not None]
                if k in _SUMMED:
                    c[k] = int(sum(vals))
                elif k in ("frames", "people"):
                    c[k] = v
                else:
                    finite = [float(x) for x in vals if np.isfinite(x)]
                    c[k] = float(np.mean(finite)) if finite else float("nan")
        c["seeds"] = len(members)
        c.pop("seed", None)
        out.append(c)
    return out


def summary(rows: list[dict]) -> list[dict]:
    """Means over scenes (after :func:`combine_seeds`) per noise, configuration and camera information; identity
    switches summed."""
    groups: dict[tuple, list[dict]] = {}
    for r in combine_seeds(rows):
        groups.setdefault((r["noise"], r["config"], r.get("camera", "full")), []).append(r)
    out = []
    for (noise, config, camera), members in groups.items():
        s = {"noise": noise, "config": config, "camera": camera, "scenes": len(members), "seeds": members[0]["seeds"]}
        for k in ("mpjpe_mm", "pa_mpjpe_mm", "root_mm", "accel_mm_per_frame2", "height_mm", "coverage"):
            vals = [float(m[k]) for m in members if m.get(k) is not None and np.isfinite(m[k])]
            s[k] = float(np.mean(vals)) if vals else float("nan")
        s["id_switches"] = int(sum(m["id_switches"] for m in members))
        out.append(s)
    return out


def markdown(rows: list[dict]) -> str:
    """Per scene (averaged over noise seeds where there are several), then the means over scenes."""
    seeds = max((int(r.get("seed", 0)) for r in rows), default=0) + 1
    rows = combine_seeds(rows)
    calib = any(r.get("camera", "full") != "full" for r in rows)
    lines = [f"Means over {seeds} detector-noise seeds per scene (identity switches summed).", ""] if seeds > 1 else []
    head = ("| scene | noise | configuration | MPJPE mm | PA-MPJPE mm | abs. MPJPE mm | root mm (% depth) | "
            "accel mm/f² | bone mm | height mm | coverage | false tracks | id switches | ms/frame |")  # fmt: skip
    if calib:
        head += " camera given | camera height err % | pitch err ° | focal err % |"
    lines += [head, "|" + "---|" * (18 if calib else 14)]

    def g(r, k, fmt="{:.0f}"):
        v = r.get(k, float("nan"))
        return "–" if v is None or (isinstance(v, float) and np.isnan(v)) else fmt.format(v)

    for r in rows:
        cells = ""
        if calib:
            errors = " | ".join(g(r, k, "{:+.1f}") for k in ("cam_height_err_pct", "pitch_err_deg", "focal_err_pct"))
            cells = f" {r.get('camera', 'full')} | {errors} |"
        lines.append(
            f"| {r['scene']} ({r['people']}) | {r['noise']} | {r['config']} | {g(r, 'mpjpe_mm')} | "
            f"{g(r, 'pa_mpjpe_mm')} | {g(r, 'abs_mpjpe_mm')} | "
            f"{g(r, 'root_mm')} ({g(r, 'root_pct_depth', '{:.1f}')}%) | {g(r, 'accel_mm_per_frame2', '{:.1f}')} | "
            f"{g(r, 'bone_mm')} | {g(r, 'height_mm')} | {g(r, 'coverage', '{:.1%}')} | "
            f"{g(r, 'false_track_rate', '{:.1%}')} | {r['id_switches']} | {g(r, 'ms_per_frame', '{:.1f}')} |" + cells
        )
    lines += ["", "Means over the scenes:", "",
              "| noise | configuration | camera given | scenes | MPJPE mm | PA-MPJPE mm | root mm | accel mm/f² | "
              "height mm | coverage | id switches |", "|" + "---|" * 11]  # fmt: skip
    for s in summary(rows):
        lines.append(
            f"| {s['noise']} | {s['config']} | {s['camera']} | {s['scenes']} | {g(s, 'mpjpe_mm', '{:.1f}')} | "
            f"{g(s, 'pa_mpjpe_mm', '{:.1f}')} | {g(s, 'root_mm')} | {g(s, 'accel_mm_per_frame2', '{:.1f}')} | "
            f"{g(s, 'height_mm')} | {g(s, 'coverage', '{:.1%}')} | {s['id_switches']} |"
        )
    return "\n".join(lines) + "\n"


def main(args) -> int:
    seeds = getattr(args, "seeds", None)
    seeds = 1 if seeds is None else seeds
    if seeds < 1:
        raise UsageError(f"--seeds {seeds}: must be at least 1")
    shared = Path(args.shared).resolve()
    if not (shared / MOCAP).is_dir():
        raise UsageError(f"{shared / MOCAP}: motion capture not found (pass --shared PATH to the shared/ folder)")
    scenes = args.scenes.split(",") if args.scenes else (["walk", "cross4"] if args.quick else list(SCENES))
    noises = args.noise.split(",") if args.noise else (["realistic"] if args.quick else ["low", "realistic"])
    configs = args.configs.split(";") if args.configs else (["default", "paper"] if args.quick else list(CONFIGS))
    for s in scenes:
        if s not in SCENES:
            raise UsageError(f"unknown scene '{s}' (known: {', '.join(SCENES)})")
    for c in configs:
        if c not in CONFIGS:
            raise UsageError(f"unknown configuration '{c}' (known: {'; '.join(CONFIGS)})")
    frames = args.frames or (60 if args.quick else None)
    t = time.perf_counter()
    cameras = tuple(args.camera.split(",")) if args.camera else ("full",)
    for c in cameras:
        if c not in CAMERA_INFO:
            raise UsageError(f"--camera {c}: unknown (known: {', '.join(CAMERA_INFO)})")
    rows = run_eval(shared, scenes=scenes, noises=noises, configs=configs, frames=frames, progress=not args.quiet,
                    cameras=cameras, offline=getattr(args, "offline", False), seeds=seeds)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.md").write_text(markdown(rows))
    (out / "eval.json").write_text(json.dumps(rows, indent=1, default=float))
    print(markdown(rows))
    print(f"wrote {out / 'eval.md'} and {out / 'eval.json'} in {time.perf_counter() - t:.0f} s")
    return 0
