"""Evaluation: accuracy metrics against ground truth (and, from the mocap evaluation, scenes and noise)."""

from .metrics import SequenceScorer, mpjpe, pa_mpjpe

__all__ = ["SequenceScorer", "mpjpe", "pa_mpjpe"]
