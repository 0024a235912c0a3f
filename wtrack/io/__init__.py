"""Inputs: keypoint files (OpenPose, COCO results, wtrack NPZ), frame sources (video, images, webcam), cameras,
and an ONNX 2D pose detector."""

from .camera_files import load_camera
from .keypoints import KeypointSequence, open_keypoints, read_coco_results, read_npz, read_openpose, write_npz

__all__ = [
    "KeypointSequence",
    "load_camera",
    "open_keypoints",
    "read_coco_results",
    "read_npz",
    "read_openpose",
    "write_npz",
]
