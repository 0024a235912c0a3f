"""Self-calibration: the floor (camera height, pitch, roll) and, where observable, the focal length, from people.

Evidence: every detection with its bottom and top ``upright`` groups visible (the skeleton file's axis groups;
human: ankles, hips, shoulders, ears) is a sample of a person's vertical axis. Two cues give world up u in the
camera frame:

* convergence — an upright person's axis is parallel to world up, so the plane through the camera centre and the
  axis points contains u: u is the direction most nearly inside all those planes (the smallest eigenvector of
  Σ w·n·nᵀ of their normals), by iteratively reweighted least squares so that people who sit, bend or are cut off
  weigh little; people leaning as they walk make it noisy, and people all in one image column leave the pitch free;
* horizon — with u known, each sample's stature relative to the camera height follows from its foot and top rays
  (the foot meets the floor u·x = −h, the top lies straight above it). Under a wrong pitch a person's measured
  stature drifts as they walk toward or away from the camera, and people at different distances disagree; the
  pitch is the one without drift (within each person, and between people, combined by their variances; where the
  two conflict, or the tracks' own drifts disagree, between people only), searched over every plausible pitch.

The two pitches are combined by their variances. One camera cannot see absolute scale: the camera height is fixed
by the population's mean stature (the skeleton's default size, 1.70 m for the human skeleton), so the median person
is of that height and everyone else is measured against the floor. The focal length, when sought, is the one under
which the two pitch cues agree; that rarely has a clear answer (a level camera, or people at one distance, leave it
open) and the estimate then says so and keeps the given focal length.

World frame of the estimate: Z up with the floor at z = 0, the origin on the floor below the camera, X along the
camera's x axis projected onto the floor.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .camera import Camera
from .roles import LayoutRoles, group_mean

MIN_SAMPLES = 30
"""Upright-person samples needed before a floor estimate is made."""
MAX_ESTIMATE_SAMPLES = 1500
"""An estimate uses at most this many samples, evenly spread over those kept (about 40 ms on one CPU core)."""
UP_PRIOR = 2.0e-4
"""Weight of the pull of the up estimate toward image up, relative to the samples' total weight."""
DEGENERATE_SPREAD = 0.02
"""The samples' axis planes must differ by more than about 8° (this eigenvalue of their normals' scatter) for the
pitch to be read from them; the eval's scenes give 0.06-0.09, a couple dancing in the image centre 0.008."""
DEGENERATE_PRIOR = 0.05
FOV_RANGE_DEG = (25.0, 130.0)
"""Horizontal fields of view searched when the focal length is unknown."""
MAX_BEND = 0.05
"""Largest sideways offset of an axis point from the foot-top line, as a fraction of its length, of an upright
sample (about 3°)."""
MAX_PROPORTION = 0.10
"""Largest difference between where an axis point divides the foot-top line and where it does standing."""
FOCAL_AGREEMENT_DEG = 1.0
"""The convergence and horizon cues must agree within this [deg] at the estimated focal length."""
FOCAL_SHARPNESS = 1.3
"""... and agree so only over focal lengths within this ratio of each other (a distinct optimum)."""
HORIZON_PITCH_RANGE_DEG = (-30.0, 60.0)
"""Pitches searched by the horizon cue [deg], whatever the convergence cue said: under heavy detector noise, or
with few people in a narrow band of columns, the convergence cue can be 10-30° off (wtrack eval's poses scene:
20.6° for 7°), beyond any window around it."""
LEVEL_SD_DEG = 10.0
"""Where the convergence cue cannot see the pitch, the level camera it assumes is taken as this uncertain [deg]
(cameras are mostly held or mounted within about ±10° of level) when the horizon cue is weighed against it."""
STATURE_SPREAD = 0.03
"""Standard deviation of the log statures of people seen together (about 5 cm at 1.70 m; adults at large spread
by about 4%): the least scatter the horizon cue's between-person drift is given."""
DRIFT_CONFLICT = 3.0
"""Within- and between-person drifts further apart than this many standard errors conflict, as do tracks' own
drifts scattered this far beyond their errors (the between-person drift is then kept alone)."""
HORIZON_STEP_DEG = 3.0
"""The horizon cue's search step [deg]; the crossing is interpolated between steps."""
MIN_LOG_SIZE_SPREAD = 0.05
"""People's image sizes (axis lengths) must spread by this much (sd of their log) for the horizon cue: the drift
of statures with distance is read only where distances differ. Image size stands in for distance because it does
not depend on the pitch being tested (distances along the foot rays do, and under a wrong pitch their spread
shrinks: the poses scene's 4.5-7.5 m looked like one distance from 20.6°)."""


@dataclass
class FloorEstimate:
    """A self-calibration result.

    Attributes:
        up_cam: world up in the camera frame, unit, shape [3].
        camera_height: camera height above the floor [m] (from the population's mean stature).
        focal: focal length [px] used (estimated when ``focal_estimated``).
        pitch_deg: downward tilt of the optical axis [deg]; roll_deg: rotation about it [deg].
        samples: samples used; inlier_fraction: fraction of them judged upright.
        focal_estimated: whether the focal length was estimated here.
        pitch_observable: False when the people stood in too narrow a band of the image for the tilt toward the
            camera to be read (the estimate then assumes a level camera).
        focal_observable: with focal estimation, False when the evidence held no clear optimum (people at one
            distance, or a level camera) and the given focal length was kept.
        height_sd, pitch_sd_deg, focal_sd: bootstrap standard deviations (None until :meth:`SelfCalibration.
            uncertainty` has run).
    """

    up_cam: np.ndarray
    camera_height: float
    focal: float
    pitch_deg: float
    roll_deg: float
    samples: int
    inlier_fraction: float
    focal_estimated: bool = False
    pitch_observable: bool = True
    focal_observable: bool | None = None
    height_sd: float | None = None
    pitch_sd_deg: float | None = None
    focal_sd: float | None = None

    def camera(self, base: Camera) -> Camera:
        """``base`` with the estimated focal length and the floor as its world frame (R, t), its ``sources`` and
        ``estimate`` saying what was estimated."""
        u = self.up_cam / np.linalg.norm(self.up_cam)
        x = np.array([1.0, 0.0, 0.0]) - u[0] * u  # camera x projected onto the floor
        x /= np.linalg.norm(x)
        y = np.cross(u, x)
        R = np.stack([x, y, u], axis=1)  # columns: world axes in the camera frame, so R maps world → camera
        t = R @ np.array([0.0, 0.0, -self.camera_height])  # the camera centre is h above the world origin
        fx, fy = (self.focal, self.focal * base.fy / base.fx) if self.focal_estimated else (base.fx, base.fy)
        sources = dict(base.sources or {"fx": "given", "fy": "given", "cx": "given", "cy": "given"})
        if self.focal_estimated:
            sources.update(fx="estimated", fy="estimated")
        sources.update(R="estimated", t="estimated")
        return Camera(fx, fy, base.cx, base.cy, base.width, base.height, dist=base.dist, R=R, t=t, sources=sources,
                      estimate=self.report())  # fmt: skip

    def summary(self) -> str:
        """One line for a person: what was estimated, with its uncertainty where known."""
        pm = lambda v, unit: f" ± {v:.2g}{unit}" if v is not None else ""  # noqa: E731
        text = (f"camera {self.camera_height:.2f} m above the floor{pm(self.height_sd, ' m')}, pitched "
                f"{self.pitch_deg:.1f}°{pm(self.pitch_sd_deg, '°')} down, roll {self.roll_deg:.1f}°")  # fmt: skip
        if self.focal_estimated:
            text += f", focal length {self.focal:.0f} px{pm(self.focal_sd, ' px')}"
        elif self.focal_observable is False:
            text += " (focal length not observable from these people: kept)"
        if not self.pitch_observable:
            text += " (pitch not observable: everyone stood in one image column; assumed level)"
        return text + f"; from {self.samples} person-frames, scale from a mean stature of the population"

    def report(self) -> dict:
        """The estimate as JSON-ready numbers."""
        out = {"camera_height_m": self.camera_height, "pitch_deg": self.pitch_deg, "roll_deg": self.roll_deg,
               "focal_px": self.focal, "focal_estimated": self.focal_estimated, "samples": self.samples,
               "inlier_fraction": self.inlier_fraction, "pitch_observable": self.pitch_observable}  # fmt: skip
        if self.focal_observable is not None:
            out["focal_observable"] = self.focal_observable
        for k in ("height_sd", "pitch_sd_deg", "focal_sd"):
            if getattr(self, k) is not None:
                out[k] = getattr(self, k)
        return out


@dataclass
class Samples:
    """Per-detection evidence on the upright axis: G group points [px] (undistorted) with their validity, their
    rest heights (fractions of size), the frame each came from and its track (the same person across frames, -1
    when unknown); lists of per-frame arrays."""

    points: list[np.ndarray] = field(default_factory=list)  # [n, G, 2]
    valid: list[np.ndarray] = field(default_factory=list)  # [n, G] bool
    frac: list[np.ndarray] = field(default_factory=list)  # [n, G]
    frame: list[np.ndarray] = field(default_factory=list)  # [n]
    track: list[np.ndarray] = field(default_factory=list)  # [n], -1 where unknown

    def arrays(self) -> tuple[np.ndarray, ...]:
        return tuple(np.concatenate(a) for a in (self.points, self.valid, self.frac, self.frame, self.track))


def _rays(px: np.ndarray, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Camera-frame rays (z = 1) of pixels [..., 2]."""
    return np.stack([(px[..., 0] - cx) / fx, (px[..., 1] - cy) / fy, np.ones(px.shape[:-1])], axis=-1)


def axis_normals(rays: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Unit normals [N, 3] of the planes through the camera centre that best contain each sample's axis rays
    ([N, G, 3], ``valid`` [N, G]): the smallest eigenvector of Σ_j r̂ r̂ᵀ."""
    r = rays / np.linalg.norm(rays, axis=-1, keepdims=True) * valid[..., None]
    _, vecs = np.linalg.eigh(np.einsum("nga,ngb->nab", r, r))
    return vecs[:, :, 0]


def estimate_up(normals: np.ndarray, foot_rays: np.ndarray, top_rays: np.ndarray, weight: np.ndarray,
                iterations: int = 10) -> tuple[np.ndarray, np.ndarray, bool]:  # fmt: skip
    """World up in the camera frame from N samples' axis-plane normals: (u [3], inlier weights in [0, 1] [N],
    whether the tilt toward or away from the camera was observable).

    u is the unit vector closest to lying in every plane: IRLS with Cauchy weights on |n·u|, the sine of the
    angle by which a sample's axis leans out of the vertical. A weak prior toward image up (``UP_PRIOR``) keeps it
    defined. When the samples stand in too narrow a band of image columns, their planes nearly coincide and up is
    free within them (leaning dancers then pull it anywhere): the prior is then made strong, which gives the
    level camera's answer, and the estimate says the pitch was not observable.
    """
    prior = np.array([0.0, -1.0, 0.0])
    off_prior = np.eye(3) - np.outer(prior, prior)
    observable = True
    for strength in (UP_PRIOR, DEGENERATE_PRIOR):
        w = weight.copy()
        for _ in range(iterations):
            scatter = np.einsum("n,na,nb->ab", w, normals, normals) / max(w.sum(), 1e-12)
            evals, vecs = np.linalg.eigh(scatter + strength * off_prior)
            u = vecs[:, 0]
            e = np.abs(normals @ u)
            scale = max(1.5 * np.median(e), 0.01)  # ≥ 0.6°: detector noise alone leans samples by about that much
            w = weight / (1.0 + (e / scale) ** 2)
        if np.linalg.eigvalsh(scatter)[1] >= DEGENERATE_SPREAD:
            break
        observable = False
    # Sign: the top is above the foot.
    fr = foot_rays / np.linalg.norm(foot_rays, axis=1, keepdims=True)
    tr = top_rays / np.linalg.norm(top_rays, axis=1, keepdims=True)
    if np.median(tr @ u - fr @ u) < 0:
        u = -u
    return u, w / np.maximum(weight, 1e-12), observable


def relative_statures(foot_rays, top_rays, foot_frac, top_frac, u) -> tuple[np.ndarray, np.ndarray]:
    """Each sample's stature over the camera height, and its distance along the foot ray over the camera height.

    Unknowns per sample (camera height 1): foot depth s_f, top depth s_t and stature H with
    u·(s_f r_f) = −1 + g·H (the foot keypoint is g·H above the floor) and s_f r_f + (t − g)·H·u = s_t r_t.
    """
    N = len(foot_rays)
    A = np.zeros((N, 4, 3))
    b = np.zeros((N, 4))
    A[:, 0, 0] = foot_rays @ u
    A[:, 0, 2] = -foot_frac
    b[:, 0] = -1.0
    A[:, 1:, 0] = foot_rays
    A[:, 1:, 1] = -top_rays
    A[:, 1:, 2] = (top_frac - foot_frac)[:, None] * u[None]
    AtA = np.einsum("nia,nib->nab", A, A)
    Atb = np.einsum("nia,ni->na", A, b)
    with np.errstate(all="ignore"):
        x = np.linalg.solve(AtA + 1e-12 * np.eye(3), Atb[..., None])[..., 0]
    return x[:, 2], x[:, 0] * np.linalg.norm(foot_rays, axis=1)


def _rotate_pitch(u: np.ndarray, angle: float) -> np.ndarray:
    """``u`` turned by ``angle`` [rad] about the camera's horizontal axis u × z (a change of pitch, not of roll)."""
    a = np.cross(u, [0.0, 0.0, 1.0])
    a /= max(np.linalg.norm(a), 1e-12)
    return u * np.cos(angle) + np.cross(a, u) * np.sin(angle) + a * (a @ u) * (1 - np.cos(angle))


def _fit_line(x: np.ndarray, y: np.ndarray, w: np.ndarray, min_sd: float = 0.0) -> tuple[float, float]:
    """Robust weighted slope of y on x through the weighted means (two passes, residuals beyond 3 MADs dropped) and
    its variance; (0, inf) when x does not vary. ``min_sd``: the least residual scatter assumed (then two points
    give a slope and a variance)."""
    keep = w > 0
    slope, var = 0.0, np.inf
    for _ in range(2):
        ww = w * keep
        if ww.sum() <= 0 or keep.sum() < (2 if min_sd > 0 else 3):
            return 0.0, np.inf
        dx = x - np.average(x, weights=ww)
        dy = y - np.average(y, weights=ww)
        sxx = np.sum(ww * dx * dx)
        if sxx <= 1e-12 * ww.sum():
            return 0.0, np.inf
        slope = float(np.sum(ww * dx * dy) / sxx)
        res = dy - slope * dx
        sd = 1.4826 * np.median(np.abs(res[keep])) + 1e-9
        keep = keep & (np.abs(res) < 3 * sd)
        sd = max(sd, min_sd)
        var = float(sd * sd * np.sum(ww) / max(keep.sum(), 1) / sxx)
    return slope, var


def _heterogeneous(x: np.ndarray, y: np.ndarray, w: np.ndarray, inv: np.ndarray, tracks: np.ndarray) -> bool:
    """Whether the tracks' own drifts (slopes of y on x, each track's samples discounted as in :func:`_slope`)
    disagree beyond their errors: Cochran's Q over the tracks of at least 10 samples above its mean plus
    ``DRIFT_CONFLICT`` standard deviations (a χ² of n - 1 degrees of freedom)."""
    b, v = [], []
    for t in np.nonzero(tracks)[0]:
        m = inv == t
        if m.sum() >= 10:
            bi, vi = _fit_line(x[m], y[m], w[m])
            if np.isfinite(vi) and vi > 0:
                b.append(bi)
                v.append(vi * max(1.0, m.sum() / 10.0))
    if len(b) < 2:
        return False
    b, v = np.array(b), np.array(v)
    mean = np.sum(b / v) / np.sum(1 / v)
    q = np.sum((b - mean) ** 2 / v)
    return bool(q > len(b) - 1 + DRIFT_CONFLICT * np.sqrt(2 * (len(b) - 1)))


def _slope(x: np.ndarray, y: np.ndarray, w: np.ndarray, group: np.ndarray) -> tuple[float, float]:
    """The drift of y with x: the within-person slope (each track's own mean removed: a person's stature, whatever
    it is, must not drift with their distance) and the between-person slope (track means against each other,
    one point per person: people's statures differ) combined by their variances. People walking toward or away
    from the camera inform the first; people at different distances the second. Where the two conflict, or the
    tracks' own slopes disagree (:func:`_heterogeneous`), the between-person slope alone. Returns (slope, variance)."""
    # A sample of no known track (a detection the tracker did not match) is a person of its own, not one with
    # every other unmatched detection (lumped together they made a "person" whose stature drifted with distance
    # as much as false and partial detections do).
    group = np.where(group < 0, group.max(initial=0) + 1 + np.arange(len(group)), group)
    _, inv = np.unique(group, return_inverse=True)
    sw = np.bincount(inv, w)
    mx = np.bincount(inv, w * x) / np.maximum(sw, 1e-12)
    my = np.bincount(inv, w * y) / np.maximum(sw, 1e-12)
    b_in, v_in = _fit_line(x - mx[inv], y - my[inv], w)
    count = np.bincount(inv)
    tracks = count >= 3
    # Between people the residual is at least the spread of their statures (STATURE_SPREAD), which two or three
    # people cannot show themselves: with it, two people at two distances give a slope of honest variance.
    fit_bt = tracks.sum() >= 2
    b_bt, v_bt = (
        _fit_line(mx[tracks], my[tracks], np.ones(int(tracks.sum())), STATURE_SPREAD) if fit_bt else (0.0, np.inf)
    )
    # Samples of one person are correlated frame to frame: count each track's samples as a few independent ones.
    v_in *= max(1.0, float(np.median(count[tracks])) / 10.0) if tracks.any() else 1.0
    if not np.isfinite(v_in) and not np.isfinite(v_bt):
        return 0.0, np.inf
    a_in = 0.0 if not np.isfinite(v_in) else 1.0 / max(v_in, 1e-18)
    a_bt = 0.0 if not np.isfinite(v_bt) else 1.0 / max(v_bt, 1e-18)
    # Where the two disagree beyond their errors, the within-person drift holds something other than the pitch — a
    # person's measured stature changing as they walk toward or away for the detector's reasons (keypoints placed
    # differently as people grow and blur) — and only the between-person one, made honest by the statures' spread,
    # is kept. On the street video the within-person drift alone pitched the camera 22° (3.2 m up) where the
    # convergence cue and the between-person drift agree on 9-11° (1.6-1.8 m, as the rows of near and far people's
    # heads say).
    if a_bt > 0 and a_in > 0 and abs(b_in - b_bt) > DRIFT_CONFLICT * np.sqrt(v_in + v_bt):
        a_in = 0.0
    # So too where the tracks' own drifts disagree with each other beyond their errors: then they do not measure one
    # pitch. On the street video (online, the tracker's 19 tracks) seven long tracks' drifts spread by 0.7-1.6 at
    # every pitch tried, three near +1 throughout — as people's do whose image size stays while their foot rays
    # turn (standing while the handheld camera tilts) — and pitched the online estimate 16.4° (2.56 m up) against
    # 11.9° (1.95 m) without them.
    if a_in > 0 and a_bt > 0 and _heterogeneous(x, y, w, inv, tracks):
        a_in = 0.0
    return (a_in * b_in + a_bt * b_bt) / (a_in + a_bt), 1.0 / (a_in + a_bt)


def link_tracks(prev_pts: np.ndarray, prev_ids: np.ndarray, pts: np.ndarray, next_id: int) -> tuple[np.ndarray, int]:
    """Greedy frame-to-frame linking of samples into tracks (for offline calibration, where no tracker runs):
    a sample continues the nearest previous sample whose axis points are within a quarter of its axis length.
    Returns the ids [M] and the next free id."""
    ids = np.full(len(pts), -1, dtype=np.int64)
    if len(prev_pts) and len(pts):
        scale = np.maximum(np.linalg.norm(pts[:, -1] - pts[:, 0], axis=1), 1.0)
        d = np.linalg.norm(pts[:, None, [0, -1]] - prev_pts[None, :, [0, -1]], axis=-1).mean(-1) / scale[:, None]
        for _ in range(min(len(pts), len(prev_pts))):
            i, j = np.unravel_index(np.argmin(d), d.shape)
            if d[i, j] > 0.25:
                break
            ids[i] = prev_ids[j]
            d[i, :] = d[:, j] = np.inf
    new = ids < 0
    ids[new] = next_id + np.arange(new.sum())
    return ids, next_id + int(new.sum())


class SelfCalibration:
    """Accumulates upright-person evidence from detections and estimates the floor (and the focal length).

    Args:
        camera: the camera as known (intrinsics, or an image size with a guessed focal length).
        roles: the layout's keypoint roles (ground and top groups).
        mean_size: the population's mean size [m] that fixes the scale.
        estimate_focal: estimate the focal length too (only when it was not given).
        max_samples: the most recent samples kept (memory stays bounded on long runs).
    """

    def __init__(self, camera: Camera, roles: LayoutRoles, mean_size: float, *, estimate_focal: bool = False,
                 max_samples: int = 20000) -> None:  # fmt: skip
        if len(roles.upright) < 2:
            raise ValueError("self-calibration needs a skeleton whose init section names its 'upright' axis groups")
        self.base, self.roles, self.mean_size = camera, roles, float(mean_size)
        self.estimate_focal = estimate_focal
        self.max_samples = max_samples
        self.samples = Samples()
        self._count = 0

    @property
    def sample_count(self) -> int:
        return self._count

    def add(self, px: np.ndarray, vis_w: np.ndarray, frame: int, track: np.ndarray | None = None) -> None:
        """Add the candidates of one frame: undistorted keypoints [M, K, 2] [px], visible weights [M, K] and,
        where known, each candidate's track id [M] (-1: unknown)."""
        if len(px) == 0:
            return
        groups = self.roles.upright
        pts, ok, frac = [], [], []
        for g in groups:
            m, v = group_mean(px, vis_w, g)
            w = vis_w[:, g]
            pts.append(m)
            ok.append(v)
            frac.append((w * self.roles.rest_height[g]).sum(1) / np.maximum(w.sum(1), 1e-12))
        pts, ok, frac = np.stack(pts, 1), np.stack(ok, 1), np.stack(frac, 1)
        foot, top = pts[:, 0], pts[:, -1]
        keep = ok[:, 0] & ok[:, -1] & (np.linalg.norm(top - foot, axis=1) > 20.0) & (top[:, 1] < foot[:, 1])
        keep &= self._upright(pts, ok, frac)
        if not keep.any():
            return
        s = self.samples
        s.points.append(pts[keep])
        s.valid.append(ok[keep])
        s.frac.append(frac[keep])
        s.frame.append(np.full(int(keep.sum()), frame))
        s.track.append(np.full(len(px), -1, np.int64)[keep] if track is None else np.asarray(track, np.int64)[keep])
        self._count += int(keep.sum())
        if self._count > self.max_samples:
            arrays = self.samples.arrays()
            self.samples = Samples(*([a[-self.max_samples :]] for a in arrays))
            self._count = self.max_samples

    @staticmethod
    def _upright(pts: np.ndarray, ok: np.ndarray, frac: np.ndarray) -> np.ndarray:
        """Which samples look upright in the image: the axis points lie on one line (no bend at hips or neck,
        ``MAX_BEND``) and divide it as a standing body does (``MAX_PROPORTION``: not sitting, crouching or kicking)."""
        foot, top = pts[:, 0], pts[:, -1]
        axis = top - foot
        length = np.linalg.norm(axis, axis=1)
        d = axis / np.maximum(length, 1e-9)[:, None]
        rel = pts - foot[:, None]
        along = np.einsum("nga,na->ng", rel, d) / np.maximum(length, 1e-9)[:, None]
        across = np.abs(rel[..., 0] * d[:, None, 1] - rel[..., 1] * d[:, None, 0]) / np.maximum(length, 1e-9)[:, None]
        want = (frac - frac[:, :1]) / np.maximum(frac[:, -1:] - frac[:, :1], 1e-9)
        bend = np.where(ok, across, 0.0).max(1)
        prop = np.where(ok, np.abs(along - want), 0.0).max(1)
        return (bend < MAX_BEND) & (prop < MAX_PROPORTION)

    def _fit(self, focal: float, arrays) -> tuple[FloorEstimate, float] | None:
        """The estimate under ``focal`` and the disagreement [deg] of its two pitch cues (inf: only one cue).

        The vertical axes' convergence (:func:`estimate_up`) gives up u_vp. Where people are seen at several
        distances, the pitch is then refined by the horizon: the rotation of u about the camera's horizontal axis
        that makes statures stop drifting with distance. The two cues agree only under the right focal length.
        """
        pts, valid, frac, _, track = arrays
        b = self.base
        rays = _rays(pts, focal, focal * b.fy / b.fx, b.cx, b.cy)
        rf, rt = rays[:, 0], rays[:, -1]
        length = np.linalg.norm(pts[:, -1] - pts[:, 0], axis=1)
        normals = axis_normals(rays, valid)
        u, inlier, observable = estimate_up(normals, rf, rt, length**2)
        rel, dist = relative_statures(rf, rt, frac[:, 0], frac[:, -1], u)
        valid_rel = np.isfinite(rel) & (rel > 0.05) & (dist > 0)
        good = (inlier > 0.5) & valid_rel
        if good.sum() < max(10, 0.2 * len(rel)):
            return None
        disagreement = np.inf
        if np.std(np.log(length[valid_rel])) >= MIN_LOG_SIZE_SPREAD:
            # The horizon cue reads every sample, not only the convergence cue's inliers: those are the samples
            # that agree with the convergence cue's up, and when that up is wrong they bias the drift toward it
            # (wtrack eval's athletic scene at low noise: 16.4° for 8°; from every sample 10.1°).
            horizon = self._horizon_pitch(u, rf[valid_rel], rt[valid_rel], frac[valid_rel], length[valid_rel],
                                          track[valid_rel])  # fmt: skip
            if horizon is not None:
                delta, var_h = horizon
                # Both cues' pitches, combined by their variances. The convergence cue's: the samples' lean
                # spread over the information their spread across the image carries, one unit per person.
                e = np.abs(normals[good] @ u)
                lean_var = (1.4826 * np.median(e)) ** 2
                people = max(len(np.unique(track[good])), 1)
                spread = np.linalg.eigvalsh(np.einsum("na,nb->ab", normals[good], normals[good]) / good.sum())[1]
                # Where it cannot see the pitch, its level camera is a prior of LEVEL_SD_DEG: a horizon cue as
                # uncertain (two people standing still at nearly one distance) moves it only part of the way.
                var_vp = lean_var / (people * max(spread, 1e-9)) if observable else np.radians(LEVEL_SD_DEG) ** 2
                share = var_vp / (var_vp + var_h)
                u = _rotate_pitch(u, share * delta)
                rel, _ = relative_statures(rf, rt, frac[:, 0], frac[:, -1], u)
                disagreement, observable = abs(np.degrees(delta)), bool(observable or var_h < var_vp)
        h = self.mean_size / float(np.median(rel[good]))
        # Optical axis (0, 0, 1): pitch = its angle below the horizon; roll = the tilt of the camera's x axis.
        pitch = float(np.degrees(np.arcsin(np.clip(-u[2], -1, 1))))
        roll = float(np.degrees(np.arctan2(u[0], -u[1])))
        est = FloorEstimate(u, h, focal, pitch, roll, len(rel), float(good.mean()), pitch_observable=observable)
        return est, disagreement

    @staticmethod
    def _horizon_pitch(u, rf, rt, frac, length, track) -> tuple[float, float] | None:
        """The pitch change [rad] that makes relative statures stop drifting with distance, and its variance
        [rad²]; None when no pitch in ``HORIZON_PITCH_RANGE_DEG`` does.

        The drift (d log stature / d log distance) rises with the pitch through zero at the true one; beyond, where
        the horizon passes below the people's feet, it saturates and wanders. So only crossings from below zero to
        above count, and of those the one nearest the convergence cue's pitch."""
        pitch = np.degrees(np.arcsin(np.clip(-u[2], -1.0, 1.0)))
        lo, hi = HORIZON_PITCH_RANGE_DEG
        # _rotate_pitch(u, d) lowers the pitch by d: the deltas that visit every pitch in the range.
        deltas = np.radians(pitch - np.arange(lo, hi + HORIZON_STEP_DEG / 2, HORIZON_STEP_DEG))[::-1]
        slopes, variances = [], []
        for d in deltas:
            rel, dist = relative_statures(rf, rt, frac[:, 0], frac[:, -1], _rotate_pitch(u, d))
            ok = np.isfinite(rel) & (rel > 0.05) & (dist > 0)
            fit = ok.sum() > 10
            b, v = _slope(np.log(dist[ok]), np.log(rel[ok]), length[ok], track[ok]) if fit else (np.nan, np.inf)
            slopes.append(b)
            variances.append(v)
        slopes = np.array(slopes)
        finite = np.isfinite(slopes[:-1]) & np.isfinite(slopes[1:])
        cross = np.nonzero(finite & (slopes[:-1] < 0) & (slopes[1:] > 0))[0]
        if len(cross) == 0:
            return None
        k = cross[np.argmin(np.abs(deltas[cross]))]  # the crossing nearest the convergence cue's answer
        a, b = slopes[k], slopes[k + 1]
        gain = (b - a) / (deltas[k + 1] - deltas[k])  # d(slope)/d(pitch)
        return float(deltas[k] - a / gain), float(0.5 * (variances[k] + variances[k + 1]) / gain**2)

    def estimate(self) -> FloorEstimate | None:
        """The current estimate, or None while too few upright samples have been seen."""
        if self._count < MIN_SAMPLES:
            return None
        arrays = self.samples.arrays()
        stride = -(-len(arrays[0]) // MAX_ESTIMATE_SAMPLES)
        return self._estimate(tuple(a[::stride] for a in arrays) if stride > 1 else arrays)

    def _estimate(self, arrays) -> FloorEstimate | None:
        given = self._fit(self.base.fx, arrays)
        if not self.estimate_focal or given is None:
            return given[0] if given else None
        w = self.base.width or 2 * self.base.cx
        lo, hi = (0.5 * w / np.tan(np.radians(f) / 2) for f in FOV_RANGE_DEG[::-1])
        grid = np.geomspace(lo, hi, 25)
        costs = [self._fit(f, arrays) for f in grid]
        c = np.array([r[1] if r is not None else np.inf for r in costs])
        i = int(np.argmin(c))
        finite = c[np.isfinite(c)]
        # An interior optimum where the two pitch cues agree; otherwise the focal length is not observable.
        # ... and a distinct one: cues that agree over a wide range of focal lengths cannot tell them apart (wtrack
        # eval's hide scene, 60° lens: within 0.3° from 40° to 65°, and the minimum at 38° was taken).
        agree = grid[c < FOCAL_AGREEMENT_DEG]
        sharp = len(agree) > 0 and agree.max() / agree.min() <= FOCAL_SHARPNESS
        if not (
            0 < i < len(grid) - 1 and np.isfinite(c[i]) and c[i] < FOCAL_AGREEMENT_DEG and len(finite) > 3 and sharp
        ):
            est = given[0]
            est.focal_observable = False
            return est
        best_f, best = grid[i], costs[i]
        for _ in range(2):  # refine around the optimum
            step = (grid[1] / grid[0]) ** 0.5
            grid = np.geomspace(best_f / step, best_f * step, 7)
            fits = [(f, self._fit(f, arrays)) for f in grid]
            fits = [(f, r) for f, r in fits if r is not None and np.isfinite(r[1])]
            if fits:
                best_f, best = min(fits, key=lambda fr: fr[1][1])
        est = best[0]
        est.focal_estimated, est.focal_observable = True, True
        return est

    def uncertainty(self, estimate: FloorEstimate, resamples: int = 16, seed: int = 0) -> FloorEstimate:
        """``estimate`` with bootstrap standard deviations (resampling whole frames, which are correlated)."""
        pts, valid, frac, frame, track = self.samples.arrays()
        frames = np.unique(frame)
        rng = np.random.default_rng(seed)
        hs, ps, fs = [], [], []
        for _ in range(resamples):
            pick = rng.choice(frames, len(frames))
            idx = np.concatenate([np.nonzero(frame == f)[0] for f in pick])
            est = self._estimate((pts[idx], valid[idx], frac[idx], frame[idx], track[idx]))
            if est is not None:
                hs.append(est.camera_height)
                ps.append(est.pitch_deg)
                fs.append(est.focal)
        if len(hs) >= 3:
            estimate.height_sd, estimate.pitch_sd_deg = float(np.std(hs)), float(np.std(ps))
            estimate.focal_sd = float(np.std(fs)) if estimate.focal_estimated else None
        return estimate


def calibrate(frames, camera: Camera, roles: LayoutRoles, mean_size: float, *, estimate_focal: bool = False,
              keypoint_threshold: float = 0.2, with_uncertainty: bool = True) -> FloorEstimate | None:  # fmt: skip
    """Self-calibrate from a whole sequence of :class:`wtrack.Detections` at once (offline); None when too few
    upright people were seen. Keypoints are undistorted and cut to the image as the tracker does."""
    cal = SelfCalibration(camera, roles, mean_size, estimate_focal=estimate_focal)
    prev_pts, prev_ids, next_id = np.zeros((0, len(roles.upright), 2)), np.zeros(0, np.int64), 0
    for i, det in enumerate(frames):
        if len(det) == 0:
            continue
        px = np.nan_to_num(np.asarray(det.keypoints, np.float64))
        conf = np.nan_to_num(np.asarray(det.confidence, np.float64))
        conf = np.where(camera.in_image(px) & (conf >= keypoint_threshold), conf, 0.0)
        px = camera.undistort(px)
        if det.rotation is not None:
            px, ahead = camera.unrotate(px, det.rotation)
            conf = np.where(ahead, conf, 0.0)
        pts = np.stack([group_mean(px, conf, g)[0] for g in roles.upright], 1)
        ids, next_id = link_tracks(prev_pts, prev_ids, pts, next_id)
        prev_pts, prev_ids = pts, ids
        cal.add(px, conf, i, ids)
    est = cal.estimate()
    return cal.uncertainty(est) if est is not None and with_uncertainty else est
