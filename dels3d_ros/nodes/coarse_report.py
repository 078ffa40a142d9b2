"""The renderer's coarse-pose parameters, and what core/localization/coarse_pose decides for each camera frame said in
/diagnostics and logged once per burst: the GPS/IMU clock's reads, outages, the gate's refusals and
relocalizations, the camera mounting's source."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus

from ..core.localization.coarse_pose import CoarsePolicy, CoarsePoseClock, CoarseVerdict
from ..core.localization.gnss_gate import CHI2_6DOF_999, GnssGatePolicy
from ..core.localization.outage import OutagePolicy
from ..core.localization.pose_track import TrackLimits
from .runner import Param
from .shared_params import GNSS_TIMEOUT

COARSE_PARAMS = (
    GNSS_TIMEOUT,
    Param("gnss_error_after_s", OutagePolicy.error_after_s, "an outage this long (s) is an ERROR in /diagnostics "
                                                            "(a WARN before)", (0.0, 3600.0)),
    # the GPS/IMU runs on its own clock: each camera frame's coarse pose is read off its recent poses
    Param("gnss_wait_s", CoarsePolicy.wait_s, "wall time (s) a camera frame waits for a GPS/IMU pose stamped "
                                              "after it before its pose is extrapolated (or predicted)", (0.0, 60.0)),
    Param("gnss_max_gap_s", TrackLimits.max_gap_s, "GPS/IMU poses further apart than this (s) are not interpolated "
                                                   "between", (0.0, 3600.0)),
    Param("gnss_max_extrapolation_s", TrackLimits.max_extrapolation_s,
          "a frame at most this long (s) past the last GPS/IMU pose gets it extrapolated at constant velocity; "
          "further, the outage path", (0.0, 3600.0)),
    # a GPS/IMU pose far from the tracked pose is a GNSS fault, until it lasts: then the track is lost
    Param("gnss_gate", CHI2_6DOF_999, "a GPS/IMU pose whose squared Mahalanobis distance from the tracked pose "
                                      "predicted to its frame exceeds this (chi-square, 6 dof) is refused and the "
                                      "prediction rendered; 0: every one believed", (0.0, 1e9)),
    Param("gnss_lost_after_s", GnssGatePolicy.lost_after_s, "refused this long (camera time, s), the tracked pose "
                                                            "is taken as lost: the graph relocalizes from GPS/IMU",
          (0.0, 3600.0)),
)


def coarse_policy(p: dict) -> CoarsePolicy:
    """The policy COARSE_PARAMS' values say."""
    return CoarsePolicy(TrackLimits(float(p["gnss_max_gap_s"]), float(p["gnss_max_extrapolation_s"])),
                        OutagePolicy(float(p["gnss_timeout_s"]), float(p["gnss_error_after_s"])),
                        GnssGatePolicy(float(p["gnss_gate"]), float(p["gnss_lost_after_s"])), float(p["gnss_wait_s"]))


class CoarseReport:
    """What the coarse-pose clock did, in the gnss, gnss_gate and inputs diagnostics groups and the log."""

    def __init__(self, node, stats: dict, clock: CoarsePoseClock, mount) -> None:
        self.log, self.diag = node.get_logger(), node.diag
        self.gnss, self.gate, self.inputs = stats["gnss"], stats["gnss_gate"], stats["inputs"]
        self.clock, self.mount = clock, mount

    def heard(self, note: str | None, late: bool) -> None:
        """A GPS/IMU pose the track took: its note ("restart", ...) and whether its frame went on without it."""
        if note == "restart":
            self.log.info("GPS/IMU stamps jumped back (a replay looped?): its buffer starts again")
        if note is not None:
            self.gnss.count(f"{note}s")
        if late:      # its frame went on with an extrapolated or predicted pose
            self.gnss.count("late")
        if self.gnss.condition is not None:
            self.gnss.clear_condition()
            self.log.info("GPS/IMU poses again: the coarse label map follows them")

    def say(self, verdict: CoarseVerdict) -> None:
        """A frame's verdict."""
        group, read, policy = self.gnss, verdict.read, self.clock.policy
        if read is not None:
            group.count("extrapolated" if read.extrapolated_s > 0 else "interpolated")
            group.values["interpolation_span_ms"] = round(read.span_s * 1e3, 1)
            if read.extrapolated_s > 0:
                group.values["extrapolated_ms"] = round(read.extrapolated_s * 1e3, 1)
            self._say_mounting()
            self._say_gate(verdict.gate, verdict.stamp_ns * 1e-9)
        if verdict.source in ("interpolated", "extrapolated"):
            return
        if verdict.source == "without_pose":
            return group.count("frames_without_pose")
        age = verdict.outage_age_s
        if age is not None:
            group.values["age_s"] = round(age, 2)
            error = age > policy.outage.error_after_s
            if group.condition is None or (error and group.condition[0] != DiagnosticStatus.ERROR):
                self.log.warning(f"no GPS/IMU pose for {age:.1f} s: rendering at the refined pose predicted to "
                                 "each frame")
            group.set_condition(DiagnosticStatus.ERROR if error else DiagnosticStatus.WARN,
                                f"GPS/IMU stale for {age:.1f} s: rendering at the predicted pose")
        if verdict.source == "predicted":
            return group.count("predicted")
        group.count("frames_without_prediction")      # the frame goes without a coarse label map: a lost frame
        latest = self.clock.track.latest_ns
        self.log.warning(
            f"frame {verdict.stamp_ns * 1e-9:.3f} s has no coarse pose: the GPS/IMU's last is "
            f"{'none' if latest is None else f'{(latest - verdict.stamp_ns) * 1e-9:+.3f} s from it'} after "
            f"waiting {policy.wait_s} s, and no refined pose to predict from", throttle_duration_sec=5.0)

    def _say_mounting(self) -> None:
        """The mounting's source, logged when it changes (a bag without one gives nonsense)."""
        source = self.mount.source
        if self.inputs.values.get("mounting") != source:
            self.inputs.values["mounting"] = source
            self.log.info(f"camera mounting: {source}")

    def _say_gate(self, verdict: str, t: float) -> None:
        """The gate's verdict on a frame's GPS/IMU pose."""
        group, gate = self.gate, self.clock.gate
        group.values.update(last_d2=round(gate.last_d2, 2), last_distance_m=round(gate.last_distance_m, 2))
        if verdict == "refuse":
            group.count("refused")
            if group.condition is None:
                self.log.warning(f"GPS/IMU pose refused: {gate.last_distance_m:.1f} m from the tracked pose (d^2 "
                                 f"{gate.last_d2:.0f} > {gate.policy.gate:.1f}): rendering at the prediction")
            group.set_condition(DiagnosticStatus.WARN, f"GPS/IMU refused for {gate.refused_for_s(t):.1f} s: "
                                                       f"{gate.last_distance_m:.1f} m from the tracked pose")
        elif verdict == "relocalize":
            group.count("relocalizations")
            self.log.warning(f"lost: GPS/IMU has disagreed with the tracked pose for {gate.policy.lost_after_s:.1f} "
                             f"s ({gate.last_distance_m:.1f} m): relocalizing from GPS/IMU")
            group.set_condition(DiagnosticStatus.WARN, f"lost at {t:.1f} s: relocalized from GPS/IMU "
                                                       f"({gate.last_distance_m:.1f} m away)")
            self.diag.publish()        # now, not at the next period: the condition may clear before it
        elif group.condition is not None and gate.last_d2 <= gate.policy.gate:
            group.clear_condition()
            self.log.info("GPS/IMU agrees with the tracked pose again")
