"""The coarse pose of each camera frame (the paper's GPS/IMU pose, Sec. 3), chosen in one place for the graph's
renderer and the offline path (pose_path): the GPS/IMU poses on their own clock read at the frame's stamp
(pose_track), moved to the camera, tested against the tracked pose predicted to the frame (gnss_gate), and,
where there is none or it is refused, the refined pose predicted to the frame (outage). Each frame's verdict
says what was believed and why; the caller turns it into a render, counters and logs."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..geometry import Pose
from .gnss_gate import GnssGate, GnssGatePolicy
from .outage import CoarsePoseSource, OutagePolicy
from .pose_track import PoseAt, PoseTrack, TrackLimits


@dataclass(frozen=True)
class CoarsePolicy:
    limits: TrackLimits = TrackLimits()        # how far from its own stamps a GPS/IMU pose is read
    outage: OutagePolicy = OutagePolicy()      # when the prediction stands in for it
    gate: GnssGatePolicy = GnssGatePolicy()    # when a GPS/IMU pose is refused
    wait_s: float = 0.4                        # on the caller's clock: a frame waits this long for a pose after it


@dataclass(frozen=True)
class CoarseVerdict:
    """One frame's coarse pose. source: "interpolated" or "extrapolated" (the GPS/IMU read at the frame),
    "predicted" (the refined pose predicted to it), "without_pose" (none read, and predicting is off) or
    "without_prediction" (none read and nothing to predict from): pose None for the last two."""

    stamp_ns: int
    pose: Pose | None                 # the camera's, to render from
    source: str
    read: PoseAt | None = None        # the GPS/IMU pose read at the frame (base_link), believed or not
    gate: str | None = None           # the gate's verdict on it: accept, refuse or relocalize
    outage_age_s: float | None = None  # camera time since the last GPS/IMU pose, while that is an outage


@dataclass
class CoarsePoseClock:
    """Frames in (add_frame), GPS/IMU poses, odometry and refined poses in, each frame's verdict out (ready),
    in stamp order: a frame still waiting for a GPS/IMU pose after it holds back the later ones, as the pose
    CNN pairs in stamp order."""

    policy: CoarsePolicy = CoarsePolicy()
    waiting: dict[int, float] = field(default_factory=dict)     # frame stamp -> deadline on the caller's clock
    went_on_without_ns: int = -1      # the newest frame decided without a GPS/IMU pose after it

    def __post_init__(self) -> None:
        self.track = PoseTrack(self.policy.limits)
        self.source = CoarsePoseSource(self.policy.outage)
        self.gate = GnssGate(self.policy.gate)
        self.track_covariance: np.ndarray | None = None      # the last refined camera pose's (None: unknown)

    def add_gnss(self, stamp_ns: int, pose: Pose, covariance: np.ndarray | None) -> tuple[str | None, bool]:
        """A GPS/IMU pose (base_link; covariance None: unknown): the track's note (None, "duplicate",
        "out of order": refused, "restart", ...) and whether it came too late, its frame decided already."""
        note = self.track.add(stamp_ns, pose, np.zeros((6, 6)) if covariance is None else covariance)
        if note in ("duplicate", "out of order"):
            return note, False
        if note == "restart":          # a replay looped: what was decided before belongs to another drive
            self.went_on_without_ns = -1
        self.source.on_gnss(stamp_ns * 1e-9)
        return note, stamp_ns <= self.went_on_without_ns

    def add_odometry(self, stamp_s: float, linear: np.ndarray, angular: np.ndarray) -> None:
        self.source.odometry.add(stamp_s, linear, angular)

    def on_refined(self, stamp_s: float, pose: Pose, covariance: np.ndarray | None) -> None:
        """The tracked (refined) camera pose: what the gate tests against and the outage predicts from."""
        self.source.on_refined(stamp_s, pose)
        self.track_covariance = covariance

    def add_frame(self, stamp_ns: int, now: float) -> None:
        self.waiting[stamp_ns] = now + self.policy.wait_s

    def ready(self, now: float, camera_pose: Callable[[Pose], Pose]) -> list[CoarseVerdict]:
        """The verdicts of the frames decided by now (camera_pose: base_link's pose -> the camera's). A frame
        gets the GPS/IMU pose interpolated to its stamp once a pose after it came; once it waited wait_s,
        extrapolated up to the track's limit; else the refined pose predicted to it (the outage path)."""
        verdicts = []
        for stamp in sorted(self.waiting):
            waited = self.waiting[stamp] <= now
            # no better pose will come, unless the camera's clock jumped back (a looped replay) and so will this
            latest = self.track.latest_ns
            after = latest is not None and 0 <= latest - stamp <= self.track.limits.horizon_s * 1e9
            read = self.track.at(stamp, extrapolate=waited or after)
            if read is None and not (waited or after):
                break
            del self.waiting[stamp]
            if read is None or read.extrapolated_s > 0:
                self.went_on_without_ns = max(self.went_on_without_ns, stamp)
            verdicts.append(self._decide(stamp, read, camera_pose))
        return verdicts

    def _decide(self, stamp: int, read: PoseAt | None, camera_pose: Callable[[Pose], Pose]) -> CoarseVerdict:
        if read is None:
            return self._predicted(stamp, None, None)
        camera = camera_pose(read.pose)
        t, track = stamp * 1e-9, None
        if self.source.refined and self.track_covariance is not None:
            predicted = self.source.predict(t)
            if predicted is not None:
                track = (self.source.refined[-1][0], predicted, self.track_covariance)
        # the base_link covariance stands in for the camera's: a metre's lever arm adds centimetres
        gate = self.gate.check(t, camera, read.covariance, track)
        if gate == "refuse":
            return self._predicted(stamp, read, gate)
        return CoarseVerdict(stamp, camera, "extrapolated" if read.extrapolated_s > 0 else "interpolated", read, gate)

    def _predicted(self, stamp: int, read: PoseAt | None, gate: str | None) -> CoarseVerdict:
        t = stamp * 1e-9
        age = self.source.gnss_age(t) if self.source.in_outage(t) else None
        if self.policy.outage.timeout_s <= 0:
            return CoarseVerdict(stamp, None, "without_pose", read, gate)
        predicted = self.source.predict(t)
        return CoarseVerdict(stamp, predicted, "without_prediction" if predicted is None else "predicted", read,
                             gate, age)
