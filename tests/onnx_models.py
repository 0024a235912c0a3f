"""Tiny ONNX 'pose models' built with onnx.helper: constant outputs in the YOLO-pose and RTMO layouts."""

from __future__ import annotations

import numpy as np


def _constant_model(path, outputs: dict[str, np.ndarray], input_hw=(64, 64)):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, *input_hw])
    nodes, outs, inits = [], [], []
    # zero = 0 * mean(images), so every output depends on the input (onnxruntime keeps the input bound).
    nodes.append(helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0))
    inits.append(numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero_f"))
    nodes.append(helper.make_node("Mul", ["m", "zero_f"], ["zero"]))
    for name, value in outputs.items():
        inits.append(numpy_helper.from_array(value.astype(np.float32), f"{name}_c"))
        nodes.append(helper.make_node("Add", [f"{name}_c", "zero"], [name]))
        outs.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, list(value.shape)))
    graph = helper.make_graph(nodes, "tiny_pose", [inp], outs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def person_keypoints(cx: float, cy: float, scale: float) -> np.ndarray:
    """A COCO-17 standing person [17, 2] centred at (cx, cy) in input pixels, ``scale`` px tall."""
    rel = np.array([
        [0, -0.45], [0.03, -0.47], [-0.03, -0.47], [0.06, -0.45], [-0.06, -0.45], [0.12, -0.32], [-0.12, -0.32],
        [0.15, -0.12], [-0.15, -0.12], [0.16, 0.05], [-0.16, 0.05], [0.06, 0.02], [-0.06, 0.02], [0.07, 0.25],
        [-0.07, 0.25], [0.07, 0.47], [-0.07, 0.47],
    ])  # fmt: skip
    return np.array([cx, cy]) + rel * scale


def yolo_pose_model(path, persons: list[tuple[float, float, float, float]], anchors: int = 12, transpose=False):
    """YOLO-pose output [1, 56, anchors]: each (cx, cy, height, score) person, plus a weaker duplicate of the first
    (for NMS) and empty anchors."""
    out = np.zeros((anchors, 56), dtype=np.float32)
    rows = list(persons) + [(persons[0][0] + 1.0, persons[0][1] + 1.0, persons[0][2], persons[0][3] * 0.8)]
    for i, (cx, cy, h, score) in enumerate(rows):
        kp = person_keypoints(cx, cy, h)
        out[i, :5] = [cx, cy, 0.4 * h, h, score]
        out[i, 5:] = np.concatenate([kp, np.full((17, 1), 0.9)], axis=1).reshape(-1)
    arr = out[None] if transpose else out.T[None]
    return _constant_model(path, {"output0": arr})


def rtmo_model(path, persons: list[tuple[float, float, float, float]], anchors: int = 6):
    """RTMO outputs dets [1, anchors, 5] and keypoints [1, anchors, 17, 3]."""
    dets = np.zeros((1, anchors, 5), dtype=np.float32)
    kps = np.zeros((1, anchors, 17, 3), dtype=np.float32)
    rows = list(persons) + [(persons[0][0] + 1.0, persons[0][1], persons[0][2], persons[0][3] * 0.7)]
    for i, (cx, cy, h, score) in enumerate(rows):
        dets[0, i] = [cx - 0.2 * h, cy - 0.5 * h, cx + 0.2 * h, cy + 0.5 * h, score]
        kps[0, i, :, :2] = person_keypoints(cx, cy, h)
        kps[0, i, :, 2] = 0.8
    return _constant_model(path, {"dets": dets, "keypoints": kps})


def not_a_pose_model(path):
    return _constant_model(path, {"logits": np.zeros((1, 1000), dtype=np.float32)})
