"""Labels from the map for a car without 2D labels: the render's static classes, and the sky where the map leaves
the view open above the horizon."""

import numpy as np

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.datasets.map_labels import SKY, above_horizon, labels_from_map, sky_from_map
from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.labels import DEFAULT_TABLE

CAMERA = PinholeCamera(100.0, 100.0, 60.0, 40.0, 120, 80)
BUILDING, ROAD = DEFAULT_TABLE.by_name("building").id, DEFAULT_TABLE.by_name("car-lane").id
# a camera looking along the map's x, level: optical z -> map x, optical x -> -y, optical y (down) -> -z
LEVEL = Pose.from_matrix(np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5]]))


def street() -> np.ndarray:
    """A render as splats give it: road below the horizon (row 40), a building on the left up to row 10, with
    one-pixel gaps between the splats, a window the map missed in the facade and a hole in the road."""
    r = np.zeros((80, 120), np.uint8)
    r[40:, :] = ROAD
    r[10:40, :50] = BUILDING
    r[::3, :] = np.where(r[::3, :] > 0, 0, r[::3, :])         # the gaps between splats
    r[20:28, 20:30] = 0                                        # a window: open, but not to the sky
    r[60:70, 70:90] = 0                                        # a hole in the road, below the horizon
    return r


def test_the_horizon_of_a_level_camera_is_its_principal_row_and_tilts_with_the_camera():
    up = above_horizon(CAMERA, LEVEL)
    assert up[:40].all() and not up[40:].any()
    a = 0.1                                       # pitched up by 0.1 rad: the horizon drops fy tan(a) rows
    pitch = np.array([[1.0, 0, 0, 0], [0, np.cos(a), -np.sin(a), 0], [0, np.sin(a), np.cos(a), 0], [0, 0, 0, 1]])
    rows = above_horizon(CAMERA, Pose.from_matrix((LEVEL.as_matrix() @ pitch)[:3])).all(axis=1).sum()
    assert rows == 40 + round(100 * np.tan(a)), rows


def test_the_sky_is_the_open_view_above_the_horizon_not_the_splats_gaps_a_window_or_a_hole_in_the_road():
    rendered = street()
    sky = sky_from_map(rendered, CAMERA, LEVEL)
    assert sky[:8, 60:].all() and sky[15:35, 60:].all()          # open above the horizon, right of the building
    assert not sky[12:40, 5:45].any()                             # the facade with its gaps and its window
    assert not sky[40:].any()                                     # the hole in the road
    labels = labels_from_map(rendered, CAMERA, LEVEL)
    assert (labels[sky] == SKY).all() and (labels[~sky] == rendered[~sky]).all()


def test_a_view_the_map_fills_has_no_sky():
    rendered = np.full((80, 120), BUILDING, np.uint8)
    assert not sky_from_map(rendered, CAMERA, LEVEL).any()
