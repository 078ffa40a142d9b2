"""How the pose CNN answers a heading error it is given (issue 25's diagnosis of the turns): the coarse pose
set to the truth turned by -d, 0 and +d degrees about the map's vertical, one pass, and the heading error left.
The share of the offset left, (e(+d) - e(-d)) / 2d, is 0 where the CNN takes a heading error back whole and 1
where it does not see it; e(0) is what it adds to a perfect coarse pose."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Pose
from .metrics import TURNING_DEG_S, yaw_rates_deg_s


def heading_error_deg(estimate: Pose, truth: Pose) -> float:
    """The signed heading error about the map's z axis, degrees."""
    return float(np.rad2deg((estimate.rotation * truth.rotation.inv()).as_rotvec()[2]))


def heading_response(rounds, estimate, offset_deg: float = 6.0) -> dict:
    """estimate(round, coarse poses) -> poses (one CNN pass from the coarse poses as given); per turning (true
    yaw rate over TURNING_DEG_S) and straight frames: their count, the median share of the offset left and the
    median |heading error| from the truth itself."""
    errors = {}
    for d in (-offset_deg, 0.0, offset_deg):
        turn = Rotation.from_euler("z", d, degrees=True)
        errors[d] = np.array([heading_error_deg(p, q) for r in rounds for p, q in
                              zip(estimate(r, [Pose.from_rotation(turn * q.rotation, q.t) for q in r.poses]), r.poses,
                                  strict=True)])
    turning = np.concatenate([yaw_rates_deg_s(r.stamps_ns, r.poses) for r in rounds]) > TURNING_DEG_S
    left = (errors[offset_deg] - errors[-offset_deg]) / (2 * offset_deg)
    return {name: {"frames": int(mask.sum()),
                   "offset_left_median": round(float(np.median(left[mask])), 3) if mask.any() else None,
                   "error_from_truth_median_deg": round(float(np.median(np.abs(errors[0.0][mask]))), 3)
                   if mask.any() else None}
            for name, mask in (("turning", turning), ("straight", ~turning))}
