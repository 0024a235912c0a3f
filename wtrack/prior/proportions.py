"""Segment proportions of the CMU training clips against the skeleton's table: the evidence for the table's shoulder
width (and a check of the others).

    python -m wtrack.prior.proportions --shared ../shared

For every training clip of ``data/mocap/cmu_train.tar.xz`` (CMU: free for all uses; neither the prior's held-out
clips nor the Bandai Namco clips) the median distance between two joints over the clip, divided by the performer's
stature (:func:`wtrack.eval.mocap.load_clip`: limb and torso lengths over the table fractions), is compared with
the same distance in the skeleton's rest pose at size 1. Prints each segment's median ratio and its 10th and 90th
percentiles over the clips (1.0 = the table).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..eval.mocap import load_clip
from ..skeleton import load_skeleton
from .train import HELD_OUT, training_clips

SEGMENTS = {
    "shoulder width": ("l_shoulder", "r_shoulder"),
    "hip width": ("l_hip", "r_hip"),
    "thigh": ("l_hip", "l_knee"),
    "shank": ("l_knee", "l_ankle"),
    "upper arm": ("l_shoulder", "l_elbow"),
    "forearm": ("l_elbow", "l_wrist"),
    "torso": ("pelvis", "neck"),
}
"""Segment name → the two joints whose distance it is."""


def clip_ratios(path: Path) -> np.ndarray:
    """Each segment's median length in the clip over its table length at the performer's stature, [len(SEGMENTS)]
    (the default human skeleton's table)."""
    skel = load_skeleton()
    rest = skel.rest_joint_positions()
    clip = load_clip(path)
    out = []
    for a, b in SEGMENTS.values():
        ia, ib = skel.joint_index(a), skel.joint_index(b)
        got = np.nanmedian(np.linalg.norm(clip.joints[:, ia] - clip.joints[:, ib], axis=-1))
        out.append(got / clip.stature / np.linalg.norm(rest[ia] - rest[ib]))
    return np.array(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m wtrack.prior.proportions", description=__doc__.split("\n\n")[0])
    ap.add_argument("--shared", default="../shared", help="the shared data folder (holds data/mocap/cmu_train.tar.xz)")
    args = ap.parse_args(argv)
    archive = Path(args.shared) / "data" / "mocap" / "cmu_train.tar.xz"
    if not archive.is_file():
        print(f"error: {archive} not found (give --shared)", file=sys.stderr)
        return 2
    rows, skipped = [], 0
    with training_clips(archive) as files:
        for path in files:
            if path.stem in HELD_OUT:  # kept out here as from the prior: the evaluation's hard scenes use them
                continue
            try:
                rows.append(clip_ratios(path))
            except ValueError as e:  # a rig whose units cannot be told: left out, as the prior's trainer does
                print(f"  {path.stem}: skipped ({e})", file=sys.stderr)
                skipped += 1
    if not rows:
        print(f"error: no readable clip in {archive}", file=sys.stderr)
        return 2
    r = np.array(rows)
    print(f"{len(r)} clips ({skipped} skipped); segment length / table length at the performer's stature:")
    for i, name in enumerate(SEGMENTS):
        p10, med, p90 = np.percentile(r[:, i], [10, 50, 90])
        print(f"  {name:15s} median {med:.3f}   10-90%: {p10:.2f}-{p90:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
