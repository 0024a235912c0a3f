"""Deterministic mutations of valid inputs for the fuzz test: structured (JSON values replaced, keys removed) and
byte-level (truncation, bit flips)."""

from __future__ import annotations

import copy
import json
import random

import numpy as np

BAD_VALUES = [None, "x", "", [], {}, -1, 0, 1, 1e308, -1e308, 10**30, True, [[[[[]]]]], "NaN", [1, 2], {"a": 1}]


def _paths(doc, prefix=()):
    """Every (path, value) in a JSON document."""
    yield prefix, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:6]):  # the first few entries of long lists are enough
            yield from _paths(v, prefix + (i,))


def _set(doc, path, value, delete=False):
    node = doc
    for k in path[:-1]:
        node = node[k]
    if delete and isinstance(node, dict):
        del node[path[-1]]
    elif delete and isinstance(node, list):
        node.pop(path[-1])
    else:
        node[path[-1]] = value


def json_mutants(doc, count: int, seed: int) -> list[str]:
    """``count`` mutated texts of a JSON document."""
    rng = random.Random(seed)
    text = json.dumps(doc)
    paths = [p for p, _ in _paths(doc) if p]
    out = []
    for i in range(count):
        kind = i % 6
        if kind == 4:  # truncated
            out.append(text[: rng.randrange(len(text))])
            continue
        if kind == 5:  # a flipped character
            pos = rng.randrange(len(text))
            out.append(text[:pos] + rng.choice('{}[],:"0-9eE.x \\') + text[pos + 1 :])
            continue
        m = copy.deepcopy(doc)
        path = rng.choice(paths)
        if kind == 3:
            _set(m, path, None, delete=True)
        else:
            _set(m, path, rng.choice(BAD_VALUES))
        t = json.dumps(m)
        if kind == 2:  # non-standard constants many writers emit
            t = t.replace("1e+308", rng.choice(["Infinity", "-Infinity", "NaN"]))
        out.append(t)
    return out


def npz_mutants(arrays: dict, count: int, seed: int) -> list[dict | bytes]:
    """``count`` mutations of an NPZ's arrays (dicts to save) or raw broken bytes."""
    rng = np.random.default_rng(seed)
    keys = list(arrays)
    out = []
    for i in range(count):
        m = {k: np.array(v, copy=True) for k, v in arrays.items()}
        kind = i % 7
        k = keys[i % len(keys)]
        if kind == 0:
            del m[k]
        elif kind == 1:
            m[k] = np.array(["x"] * max(m[k].size, 1))
        elif kind == 2:
            m[k] = m[k].reshape(-1)[: max(m[k].size // 2, 0)]
        elif kind == 3 and m[k].dtype.kind == "f":
            m[k] = np.where(rng.random(m[k].shape) < 0.3, rng.choice([np.nan, np.inf, -np.inf, 1e30]), m[k])
        elif kind == 4 and m[k].dtype.kind in "iu":
            m[k] = m[k] + rng.integers(-(2**40), 2**40, m[k].shape)
        elif kind == 5:
            m[k] = np.zeros((0,) + m[k].shape[1:], m[k].dtype)
        else:
            out.append(b"PK\x03\x04" + bytes(rng.integers(0, 256, 64, dtype=np.uint8)))
            continue
        out.append(m)
    return out
