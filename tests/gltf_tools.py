"""Reading a GLB back (node transforms at a time, from the animation's keys) and the Khronos glTF validator."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

VALIDATOR_VERSION = "2.0.0-dev.3.10"
VALIDATE_JS = """
const validator = require('gltf-validator');
const fs = require('fs');
const data = new Uint8Array(fs.readFileSync(process.argv[2]));
validator.validateBytes(data, {maxIssues: 500}).then((r) => console.log(JSON.stringify(r.issues)))
  .catch((e) => { console.error(String(e)); process.exit(2); });
"""


def validator_dir() -> Path | None:
    """A folder with the gltf-validator npm package installed (cached), or None without Node/npm or network."""
    if shutil.which("node") is None or shutil.which("npm") is None:
        return None
    d = Path(os.environ.get("WTRACK_NPM_CACHE", Path.home() / ".cache" / "wtrack-tests")) / "gltf-validator"
    if not (d / "node_modules" / "gltf-validator").is_dir():
        d.mkdir(parents=True, exist_ok=True)
        cmd = ["npm", "install", "--silent", "--no-audit", "--no-fund", "--prefix", str(d),
               f"gltf-validator@{VALIDATOR_VERSION}"]  # fmt: skip
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            return None
    (d / "validate.js").write_text(VALIDATE_JS)
    return d


def validate(path: Path, tool: Path) -> dict:
    """The validator's ``issues`` report of a GLB: numErrors, numWarnings, ..., messages."""
    r = subprocess.run(["node", str(tool / "validate.js"), str(path)], capture_output=True, text=True, timeout=300,
                       cwd=tool)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


class GLB:
    """A GLB file read with pygltflib: accessors as arrays, node world transforms at a time."""

    def __init__(self, path: Path) -> None:
        import pygltflib

        self.gltf = pygltflib.GLTF2().load_binary(str(path))
        self.blob = self.gltf.binary_blob()
        self.parent = {c: i for i, n in enumerate(self.gltf.nodes) for c in n.children}
        self.keys: dict[tuple[int, str], tuple[np.ndarray, np.ndarray]] = {}
        for anim in self.gltf.animations:
            for ch in anim.channels:
                s = anim.samplers[ch.sampler]
                self.keys[(ch.target.node, ch.target.path)] = (self.accessor(s.input).ravel(), self.accessor(s.output))

    def accessor(self, index: int) -> np.ndarray:
        acc = self.gltf.accessors[index]
        view = self.gltf.bufferViews[acc.bufferView]
        dtype = {5126: np.float32, 5123: np.uint16, 5125: np.uint32, 5121: np.uint8}[acc.componentType]
        width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc.type]
        start = view.byteOffset + (acc.byteOffset or 0)
        return np.frombuffer(self.blob, dtype, acc.count * width, start).reshape(acc.count, width)

    def node_index(self, name: str) -> int:
        return next(i for i, n in enumerate(self.gltf.nodes) if n.name == name)

    def value(self, node: int, path: str, t: float) -> np.ndarray:
        """The node's ``path`` (translation/rotation/scale) at time ``t``: the key at or before t (exact at keys)."""
        n = self.gltf.nodes[node]
        if (node, path) in self.keys:
            times, values = self.keys[(node, path)]
            k = max(int(np.searchsorted(times, t + 1e-6, side="right")) - 1, 0)
            return values[k].astype(np.float64)
        default = {"translation": [0, 0, 0], "rotation": [0, 0, 0, 1], "scale": [1, 1, 1]}[path]
        return np.asarray(getattr(n, path) or default, dtype=np.float64)

    def world(self, node: int, t: float) -> np.ndarray:
        """The node's world matrix [4, 4] at time ``t``."""
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(self.value(node, "rotation", t)).as_matrix() * self.value(node, "scale", t)
        m[:3, 3] = self.value(node, "translation", t)
        return m if node not in self.parent else self.world(self.parent[node], t) @ m
