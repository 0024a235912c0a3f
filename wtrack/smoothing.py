"""The online output filter: a One-Euro filter (Casiez et al., CHI 2012) on each track's pose parameters.

The per-frame fit balances the keypoints against a prediction, and what detector noise is left passes into the
pose as jitter (wtrack eval, realistic noise: 47 mm/frame² acceleration error, where the truth's own is a few). A
One-Euro filter is causal and adaptive: a low cutoff while a joint is still (jitter is removed), a higher one as it
moves (lag stays small in fast motion). It runs on the reported pose only; the tracker's own state — the history
that predicts the next frame, the offline refinement's start — stays the unfiltered fit, so the filter never feeds
back into the solve.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def smoothing_factor(cutoff: np.ndarray | float, fps: float) -> np.ndarray:
    """The exponential smoothing factor α of a first-order low-pass filter with ``cutoff`` [Hz] at ``fps``."""
    r = 2.0 * np.pi * np.asarray(cutoff, dtype=np.float64) / fps
    return r / (r + 1.0)


@dataclass
class OneEuro:
    """A One-Euro filter over rows (tracks) of D-vectors (pose parameters), each row's state restarted at will.

    Args:
        min_cutoff: cutoff [Hz] of a still parameter, per parameter, shape [D] (or a scalar).
        beta: cutoff increase [Hz] per unit/s of the parameter's filtered speed, shape [D] (or a scalar).
        fps: frame rate [Hz].
        d_cutoff: cutoff [Hz] of the speed estimate itself.
    """

    min_cutoff: np.ndarray | float
    beta: np.ndarray | float
    fps: float
    d_cutoff: float = 1.0

    def step(self, x: np.ndarray, value: np.ndarray, rate: np.ndarray, restart: np.ndarray,
             scale: np.ndarray | float = 1.0) -> None:  # fmt: skip
        """Advance the rows by one frame, in place.

        Args:
            x: this frame's raw values, [n, D].
            value: the filtered values [n, D] of the last frame, overwritten with this frame's.
            rate: the filtered rates of change [unit/s], [n, D], updated.
            restart: rows whose filter starts afresh at ``x`` (a new track, a jump of the fit), [n] bool.
            scale: a factor on each row's cutoffs (``min_cutoff`` and ``beta`` alike), [n] or a scalar.
        """
        speed = (x - value) * self.fps
        a_d = smoothing_factor(self.d_cutoff, self.fps)
        rate_new = a_d * speed + (1.0 - a_d) * rate
        k = np.reshape(np.asarray(scale, dtype=np.float64), (-1, 1))
        a = smoothing_factor(k * (self.min_cutoff + self.beta * np.abs(rate_new)), self.fps)
        value_new = a * x + (1.0 - a) * value
        keep = ~restart[:, None]
        value[:] = np.where(keep, value_new, x)
        rate[:] = np.where(keep, rate_new, 0.0)
