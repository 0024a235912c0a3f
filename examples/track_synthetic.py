"""Track a synthetic two-person scene and print ids and root positions per frame.

Two people made from wtrack's own skeleton walk past each other in front of a camera 1.6 m up; their 2D keypoints
(BODY_25, with 1.5 px noise, shuffled every frame) go through the tracker, which knows nothing but the camera.

    python examples/track_synthetic.py [--device cpu|cuda] [--frames 60]
"""

from __future__ import annotations

import argparse

import warp as wp

from wtrack import Tracker, TrackerConfig
from wtrack.synth import PersonSpec, make_scene


class Example:
    def __init__(self, frames: int, device: str | None) -> None:
        persons = [
            PersonSpec(1.65, (-2.0, 5.0), (2.0, 5.2), motion="walk"),
            PersonSpec(1.85, (2.0, 6.0), (-2.0, 5.6), motion="walk", phase=1.5),
        ]
        self.scene = make_scene(persons, frames, layout="body25", noise_px=1.5, seed=1)
        self.tracker = Tracker(self.scene.camera, TrackerConfig(), layout="body25", device=device)
        self.frame = 0

    def step(self) -> None:
        states = self.tracker.update(self.scene.frames[self.frame])
        cells = []
        for s in states:
            x, y, z = s.joints_world[0] if s.joints_world is not None else s.joints_cam[0]
            cells.append(f"id {s.id} {s.status.value:<7} root ({x:+.2f}, {y:+.2f}, {z:+.2f}) m  h {s.height:.2f} m")
        print(f"frame {self.frame:3d}: " + " | ".join(cells))
        self.frame += 1


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default=None, help="Warp device, e.g. cpu or cuda:0")
    parser.add_argument("--frames", type=int, default=90, help="frames at 30 fps (the walks span them all)")
    args = parser.parse_args()
    with wp.ScopedDevice(args.device):
        example = Example(args.frames, args.device)
        for _ in range(args.frames):
            example.step()
    heights = ", ".join(f"{p.size:.2f}" for p in example.scene.persons)
    print(f"true heights of the scene's people: {heights} m (world frame: Z up, floor z = 0)")
