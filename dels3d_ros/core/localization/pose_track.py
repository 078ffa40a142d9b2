"""A pose stream on its own clock (a GNSS/INS or an EKF at 10-100 Hz) read at another sensor's stamps
(the camera's): SE(3) interpolation between the two poses around a stamp, constant-velocity extrapolation
a little past them, never across a gap. The renderer's buffer, the bag export's resampling and the drive
report's "GPS/IMU at the frame" are this one computation."""

from __future__ import annotations

import bisect
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from ..geometry import Pose

NS = 1_000_000_000


@dataclass(frozen=True)
class TrackLimits:
    """How far a pose may be read away from the stream's own stamps."""

    max_gap_s: float = 0.5             # no interpolation between two poses further apart (a dropout)
    max_extrapolation_s: float = 0.1   # past the last (or before the first) pose, at constant velocity
    horizon_s: float = 5.0             # poses kept behind the newest


@dataclass(frozen=True)
class PoseAt:
    """A pose read at a stamp: how it was made, and its covariance (6x6, [x y z rx ry rz])."""

    pose: Pose
    covariance: np.ndarray
    span_s: float           # between the two poses it came from (0: a pose at exactly that stamp)
    extrapolated_s: float   # how far beyond them (0: interpolated)


def pose_between(stamps: tuple[int, int], poses: tuple[Pose, Pose], covariances: tuple[np.ndarray, np.ndarray],
                 stamp: int) -> PoseAt:
    """The pose at `stamp` on the constant-velocity motion through the two stamped poses (slerp and lerp inside
    them, extrapolation outside)."""
    (ta, tb), (pa, pb), (ca, cb) = stamps, poses, covariances
    s = (stamp - ta) / (tb - ta)
    if 0.0 <= s <= 1.0:
        return PoseAt(pa.interpolate(pb, s), (1.0 - s) * ca + s * cb, (tb - ta) / NS, 0.0)
    # extrapolated k spans beyond the nearer pose: its error plus k times the velocity's, whose error is that of
    # two independent poses, Sigma_k = Sigma (1 + 2 k^2)
    k = s - 1.0 if s > 1.0 else -s
    near = cb if s > 1.0 else ca
    return PoseAt(pa.interpolate(pb, s), near * (1.0 + 2.0 * k * k), (tb - ta) / NS, k * (tb - ta) / NS)


class PoseTrack:
    """The stream's recent poses in stamp order; `at` reads one at any stamp the limits allow."""

    def __init__(self, limits: TrackLimits | None = None) -> None:
        self.limits = limits or TrackLimits()
        self.stamps: deque[int] = deque()
        self.poses: deque[Pose] = deque()
        self.covariances: deque[np.ndarray] = deque()

    @property
    def latest_ns(self) -> int | None:
        return self.stamps[-1] if self.stamps else None

    def add(self, stamp: int, pose: Pose, covariance: np.ndarray) -> str | None:
        """Append a pose. Returns why it was not taken ('duplicate', 'out of order'), 'gap' or 'restart' (a jump
        back of more than the horizon, as a looped replay makes: the track starts again), else None."""
        note = None
        if self.stamps:
            last = self.stamps[-1]
            if stamp == last:
                return "duplicate"
            if stamp < last:
                if last - stamp <= self.limits.horizon_s * NS:
                    return "out of order"
                self.clear()
                note = "restart"
            elif stamp - last > self.limits.max_gap_s * NS:
                note = "gap"
        self.stamps.append(stamp)
        self.poses.append(pose)
        self.covariances.append(np.asarray(covariance, np.float64).reshape(6, 6))
        while self.stamps[0] < stamp - self.limits.horizon_s * NS:
            for d in (self.stamps, self.poses, self.covariances):
                d.popleft()
        return note

    def clear(self) -> None:
        for d in (self.stamps, self.poses, self.covariances):
            d.clear()

    def at(self, stamp: int, extrapolate: bool = True) -> PoseAt | None:
        """The pose at `stamp`: interpolated between its neighbours when they are at most max_gap_s apart,
        extrapolated from the two first or last poses up to max_extrapolation_s beyond them (after the last pose
        only if `extrapolate`: a caller that can still wait for the next pose says False); None otherwise."""
        n = len(self.stamps)
        i = bisect.bisect_left(self.stamps, stamp)
        if i < n and self.stamps[i] == stamp:
            return PoseAt(self.poses[i], self.covariances[i], 0.0, 0.0)
        if n < 2 or (i == n and not extrapolate):
            return None
        a = min(max(i - 1, 0), n - 2)
        if self.stamps[a + 1] - self.stamps[a] > self.limits.max_gap_s * NS:
            return None
        got = pose_between((self.stamps[a], self.stamps[a + 1]), (self.poses[a], self.poses[a + 1]),
                           (self.covariances[a], self.covariances[a + 1]), stamp)
        return got if got.extrapolated_s <= self.limits.max_extrapolation_s else None


def resample(stamps: list[int], poses: list[Pose], at: list[int],
             limits: TrackLimits | None = None) -> list[Pose | None]:
    """A stamped pose sequence read at other stamps (each None where the limits forbid it)."""
    track = PoseTrack(replace(limits or TrackLimits(), horizon_s=float("inf")))
    zero = np.zeros((6, 6))
    for s, p in zip(stamps, poses, strict=True):
        track.add(s, p, zero)
    return [got.pose if (got := track.at(s)) is not None else None for s in at]
