"""A 2D multi-person pose detector running any compatible ONNX model through onnxruntime.

Supported output layouts (COCO-17 keypoints):
* YOLO-pose: one output ``[1, 56, N]`` (or ``[1, N, 56]``): box (cx, cy, w, h), person score, 17 × (x, y, conf),
  in letterboxed input pixels; input RGB / 255, letterbox pad 114 (Ultralytics YOLOv8/11-pose exports);
* RTMO: outputs ``dets [1, N, 5]`` (x1, y1, x2, y2, score) and ``keypoints [1, N, 17, 3]``; input BGR 0–255,
  letterbox pad 114 (rtmlib / MMPose exports).

Non-maximum suppression is done here; execution providers are chosen from what onnxruntime offers (CUDA first
when present and asked for).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..appearance import describe
from ..types import Detections

COCO17_NAMES = ["nose", "l_eye", "r_eye", "l_ear", "r_ear", "l_shoulder", "r_shoulder", "l_elbow", "r_elbow",
                "l_wrist", "r_wrist", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle"]  # fmt: skip
"""The COCO-17 keypoint names, in the models' order."""


@dataclass
class DetectorConfig:
    """Thresholds of the detector.

    Attributes:
        score_threshold: minimum person score kept.
        nms_iou: IoU above which a lower-scoring box is suppressed.
        max_persons: at most this many persons per frame (highest scores).
        appearance: compute each person's appearance descriptor (colour histograms of torso and legs,
            :mod:`wtrack.appearance`; about 0.1 ms per person) for association and re-identification.
    """

    score_threshold: float = 0.25
    nms_iou: float = 0.5
    max_persons: int = 64
    appearance: bool = True


CUDA_LIBRARIES = ("libcudart.so", "libcublasLt.so", "libcublas.so", "libcurand.so", "libcufft.so", "libnvrtc.so",
                  "libcudnn")  # fmt: skip
"""Name prefixes of the CUDA and cuDNN libraries the CUDA provider needs (cuDNN: the main library and its parts)."""


def _preload_cuda() -> int:
    """Load the CUDA and cuDNN libraries of pip-installed NVIDIA packages (``nvidia/*/lib`` in any folder on
    ``sys.path``: the ``nvidia-*`` wheels, or torch's) so that onnxruntime's CUDA provider finds them without
    LD_LIBRARY_PATH. onnxruntime's own ``preload_dlls`` looks only beside itself, which misses a torch installed in
    another folder. Libraries depend on each other, so they are loaded in rounds until none more loads. Returns how
    many were loaded."""
    import ctypes

    found = []
    for base in dict.fromkeys(sys.path):
        root = Path(base or ".") / "nvidia"
        if root.is_dir():
            found += [f for f in sorted(root.glob("*/lib/lib*.so*")) if f.name.startswith(CUDA_LIBRARIES)]
    loaded: set[str] = set()
    progress = True
    while progress:
        progress = False
        for f in found:
            if f.name in loaded:
                continue
            try:
                ctypes.CDLL(str(f), mode=ctypes.RTLD_GLOBAL)
            except OSError:
                continue  # a dependency not loaded yet: the next round
            loaded.add(f.name)
            progress = True
    return len(loaded)


def _warn_cpu(why: str) -> None:
    print(f"wtrack: {why}; the detector runs on the CPU", file=sys.stderr)


def letterbox(image: np.ndarray, size: tuple[int, int], pad: int = 114) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Resize keeping the aspect ratio and pad to ``size`` (width, height). Returns (image, scale, (dx, dy))."""
    h, w = image.shape[:2]
    tw, th = size
    s = min(tw / w, th / h)
    nw, nh = int(round(w * s)), int(round(h * s))
    resized = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_LINEAR)
    out = np.full((th, tw, 3), pad, dtype=np.uint8)
    dx, dy = (tw - nw) // 2, (th - nh) // 2
    out[dy : dy + nh, dx : dx + nw] = resized
    return out, s, (dx, dy)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Indices kept by greedy non-maximum suppression, highest score first. boxes: [N, 4] (x1, y1, x2, y2)."""
    order = np.argsort(-scores, kind="stable")
    area = np.maximum(boxes[:, 2] - boxes[:, 0], 0) * np.maximum(boxes[:, 3] - boxes[:, 1], 0)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(boxes[i, 0], boxes[rest, 0])
        yy1 = np.maximum(boxes[i, 1], boxes[rest, 1])
        xx2 = np.minimum(boxes[i, 2], boxes[rest, 2])
        yy2 = np.minimum(boxes[i, 3], boxes[rest, 3])
        inter = np.maximum(xx2 - xx1, 0) * np.maximum(yy2 - yy1, 0)
        union = area[i] + area[rest] - inter
        overlap = np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)
        order = rest[overlap <= iou]
    return np.array(keep, dtype=np.int64)


class PoseDetector:
    """Runs an ONNX pose model on BGR frames and returns COCO-17 Detections in frame pixels.

    Args:
        model: path to the .onnx file.
        device: ``"cpu"`` or ``"cuda"`` (CUDA execution provider when onnxruntime has it).
    """

    def __init__(self, model: str | Path, *, device: str = "cpu", config: DetectorConfig | None = None) -> None:
        import onnxruntime as ort

        p = Path(model)
        if not p.is_file():
            raise ValueError(f"{p}: no such model file")
        self.config = config or DetectorConfig()
        providers = ["CPUExecutionProvider"]
        want_cuda = str(device).startswith("cuda")
        if want_cuda:
            if "CUDAExecutionProvider" in ort.get_available_providers():
                _preload_cuda()
                index = str(device).partition(":")[2] or "0"
                providers.insert(0, ("CUDAExecutionProvider", {"device_id": int(index) if index.isdigit() else 0}))
            else:
                _warn_cpu("this onnxruntime has no CUDA provider (install onnxruntime-gpu in place of onnxruntime: "
                          "see README, 'GPU')")  # fmt: skip
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(p), opts, providers=providers)
        except Exception as e:  # onnxruntime raises its own exception types
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ValueError(f"{p}: onnxruntime cannot load this model ({first})") from None
        self.providers = self.session.get_providers()
        self.on_gpu = self.providers[0] == "CUDAExecutionProvider"
        """Whether the model runs on the GPU (onnxruntime's CUDA provider)."""
        if want_cuda and len(providers) > 1 and "CUDAExecutionProvider" not in self.providers:
            # onnxruntime falls back to the CPU silently when the CUDA or cuDNN libraries do not load.
            _warn_cpu("onnxruntime's CUDA provider did not start (CUDA 13 and cuDNN 9 libraries not found)")
        inputs = self.session.get_inputs()
        if len(inputs) != 1 or len(inputs[0].shape) != 4:
            raise ValueError(f"{p}: not a pose model (expected one image input [1, 3, H, W])")
        shape = inputs[0].shape
        self.input_name = inputs[0].name
        self.input_size = (
            int(shape[3]) if isinstance(shape[3], int) else 640,
            int(shape[2]) if isinstance(shape[2], int) else 640,
        )
        outs = self.session.get_outputs()
        self.kind = self._kind(outs, p)
        self.layout = "coco17"

    @staticmethod
    def _kind(outs, p: Path) -> str:
        shapes = [o.shape for o in outs]
        if len(outs) == 1 and len(shapes[0]) == 3 and (shapes[0][1] == 56 or shapes[0][2] == 56):
            return "yolo"
        if len(outs) >= 2:
            ranks = sorted(len(s) for s in shapes[:2])
            if ranks == [3, 4]:
                return "rtmo"
        raise ValueError(
            f"{p}: not a supported pose model: outputs {[list(s) for s in shapes]}; expected YOLO-pose "
            "[1, 56, N] or RTMO dets [1, N, 5] + keypoints [1, N, 17, 3]"
        )

    def preprocess(self, image: np.ndarray) -> tuple[np.ndarray, float, tuple[int, int]]:
        boxed, s, off = letterbox(image, self.input_size)
        # OpenCV's blob conversion (BGR→RGB, scale, HWC→NCHW float32 in one pass): 1.9 against 4.4 ms in NumPy.
        if self.kind == "yolo":
            return cv2.dnn.blobFromImage(boxed, 1.0 / 255.0, swapRB=True), s, off
        return cv2.dnn.blobFromImage(boxed, 1.0, swapRB=False), s, off

    def decode(self, outputs: list[np.ndarray], scale: float, offset: tuple[int, int]) -> tuple[np.ndarray, ...]:
        """(keypoints [N, 17, 2] frame px, confidence [N, 17], scores [N]) after thresholding and NMS."""
        cfg = self.config
        if self.kind == "yolo":
            out = np.asarray(outputs[0])[0]
            if out.shape[0] == 56:
                out = out.T
            scores = out[:, 4]
            m = scores >= cfg.score_threshold
            out, scores = out[m], scores[m]
            cx, cy, w, h = out[:, 0], out[:, 1], out[:, 2], out[:, 3]
            boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
            kps = out[:, 5:].reshape(-1, 17, 3)
        else:
            dets = np.asarray(outputs[0])
            kp = np.asarray(outputs[1])
            if dets.ndim == 4:  # outputs listed the other way round
                dets, kp = kp, dets
            dets, kps = dets[0], kp[0]
            scores = dets[:, 4]
            m = scores >= cfg.score_threshold
            dets, kps, scores = dets[m], kps[m], scores[m]
            boxes = dets[:, :4]
        keep = nms(boxes, scores, cfg.nms_iou)[: cfg.max_persons]
        kps = kps[keep].astype(np.float64)
        dx, dy = offset
        xy = (kps[..., :2] - np.array([dx, dy])) / scale
        return xy, np.clip(kps[..., 2], 0.0, 1.0), scores[keep].astype(np.float64)

    def __call__(self, image: np.ndarray, index: int | None = None) -> Detections:
        """Detect every person in one BGR frame."""
        if image is None or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError("detector input must be a BGR image of shape [H, W, 3]")
        x, s, off = self.preprocess(image)
        outputs = self.session.run(None, {self.input_name: x})
        xy, conf, score = self.decode(outputs, s, off)
        app = describe(image, xy, conf, COCO17_NAMES) if self.config.appearance else None
        return Detections(xy, conf, self.layout, score=score, index=index, appearance=app)
