"""Spooled recordings (per-frame arrays on disk): the same exports as in memory, the file gone after close, and the
CLI leaving no spool behind."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from wtrack import Tracker, TrackerConfig
from wtrack.export import to_bvh, to_gltf, to_json, to_usd
from wtrack.record import Recording
from wtrack.spool import SPOOL_PREFIX, remove_stale_spools
from wtrack.synth import PersonSpec, make_scene


@pytest.fixture(scope="module")
def states():
    people = [
        PersonSpec(1.68, (-2.0, 5.0), (2.0, 5.5), motion="walk"),
        PersonSpec(1.85, (1.0, 4.2), (1.0, 4.2), motion="wave", facing=-np.pi / 2, first=10, last=40),
    ]
    scene = make_scene(people, 55, layout="body25", noise_px=1.0, seed=11)
    tr = Tracker(scene.camera, TrackerConfig(max_age=0), layout="body25")
    return tr, [(d.index, tr.update(d)) for d in scene.frames]


def _record(tr, frames, spool):
    rec = Recording.for_tracker(tr, 30.0, spool=spool)
    for index, st in frames:
        rec.add(index, st)
    return rec


def test_spooled_exports_equal_in_memory_ones(states, tmp_path):
    """JSON, BVH, USD and GLB of a spooled recording are those of the same recording in memory (byte for byte where
    the writer is deterministic), after trimming and selecting too."""
    tr, frames = states
    mem = _record(tr, frames, None)
    spooled = _record(tr, frames, tmp_path)
    assert spooled.spooled and len(list(tmp_path.glob(f"{SPOOL_PREFIX}*"))) == 1
    for name, rec in (("mem", mem), ("spool", spooled)):
        shown = rec.for_export(5).select({0, 1}, (3, 50))
        to_json(shown, tmp_path / f"{name}.json", extra={"summary": {"frames": 55}}, chunk=7)
        to_bvh(shown, tmp_path / f"{name}_bvh")
        to_usd(shown, tmp_path / f"{name}.usda")
        to_gltf(shown, tmp_path / f"{name}.glb")
    assert (tmp_path / "mem.json").read_bytes() == (tmp_path / "spool.json").read_bytes()
    assert (tmp_path / "mem.glb").read_bytes() == (tmp_path / "spool.glb").read_bytes()
    for p in sorted((tmp_path / "mem_bvh").iterdir()):
        assert p.read_bytes() == (tmp_path / "spool_bvh" / p.name).read_bytes()
    strip = lambda t: "\n".join(line for line in t.splitlines() if "doc" not in line)  # noqa: E731
    assert strip((tmp_path / "mem.usda").read_text()) == strip((tmp_path / "spool.usda").read_text())
    doc = json.loads((tmp_path / "spool.json").read_text())
    assert [f["index"] for f in doc["frames"]] == list(range(3, 50)) and doc["summary"] == {"frames": 55}
    spooled.close()
    assert not list(tmp_path.glob(f"{SPOOL_PREFIX}*"))
    mem.close()  # a no-op in memory


def test_chunked_json_equals_one_chunk(states, tmp_path):
    tr, frames = states
    rec = _record(tr, frames, None)
    to_json(rec, tmp_path / "a.json", chunk=1)
    to_json(rec, tmp_path / "b.json", chunk=100_000)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()


def test_cli_leaves_no_spool_and_cleans_stale_ones(tmp_path, states):
    """`wtrack track` spools beside its outputs and removes the file at the end; a stale spool of a killed run is
    removed by the next run, a fresh one (another run still writing) is left alone."""
    from wtrack.cli import main
    from wtrack.io.keypoints import write_npz

    tr, frames = states
    scene = make_scene([PersonSpec(1.7, (-1.0, 5.0), (1.0, 5.0))], 12, layout="body25")
    npz = write_npz(tmp_path / "kp.npz", scene.frames, fps=30.0)
    out = tmp_path / "out"
    out.mkdir()
    stale, fresh = out / f"{SPOOL_PREFIX}old.bin", out / f"{SPOOL_PREFIX}new.bin"
    stale.write_bytes(b"x")
    fresh.write_bytes(b"y")
    os.utime(stale, (1, 1))
    assert main(["track", "--keypoints", str(npz), "--size", "1280x720", "--out", str(out / "r.json"),
                 "--quiet"]) == 0  # fmt: skip
    assert sorted(p.name for p in out.iterdir()) == [fresh.name, "r.json"]
    remove_stale_spools(out, older_than_s=-1)
    assert sorted(p.name for p in out.iterdir()) == ["r.json"]
