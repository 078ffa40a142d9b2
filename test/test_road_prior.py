import numpy as np
import pytest

from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.road_prior import RoadGrid

ROAD = DEFAULT_TABLE.by_name("car-lane").id
BUILDING = DEFAULT_TABLE.by_name("building").id


def random_grid(seed: int, shape=(40, 60)) -> RoadGrid:
    rng = np.random.default_rng(seed)
    mask = rng.random(shape) < 0.03
    mask[rng.integers(shape[0]), rng.integers(shape[1])] = True
    return RoadGrid((-1.0, 2.0), 0.05, mask)


@pytest.mark.parametrize("seed", range(5))
def test_nearest_road_cell_is_exact(seed):
    grid = random_grid(seed)
    road = np.argwhere(grid.mask)
    near = grid.nearest_road_cell
    for r, c in np.random.default_rng(seed).integers(0, [40, 60], (50, 2)):
        best = np.min(np.hypot(*(road - [r, c]).T))
        assert np.hypot(near[0, r, c] - r, near[1, r, c] - c) == pytest.approx(best)
        assert grid.mask[near[0, r, c], near[1, r, c]]
    off = grid.offsets()
    assert np.all(off[:, grid.mask] == 0)


@pytest.mark.parametrize("seed", range(3))
def test_the_nearest_road_cell_searched_around_a_cell_is_the_whole_grids_transforms(seed):
    rng = np.random.default_rng(seed)
    mask = np.zeros((700, 900), bool)
    for r, c in rng.integers(0, [700, 900], (6, 2)):          # a few roads, far apart: windows must grow
        mask[max(0, r - 2):r + 3, :] |= rng.random() < 0.5
        mask[:, max(0, c - 2):c + 3] |= rng.random() < 0.5
    mask[rng.integers(700), rng.integers(900)] = True
    grid = RoadGrid((0.0, 0.0), 0.05, mask)
    table = RoadGrid((0.0, 0.0), 0.05, mask).nearest_road_cell
    for r, c in rng.integers(0, [700, 900], (300, 2)):
        nr, nc = grid.nearest_road_cell_of(int(r), int(c))
        assert mask[nr, nc]
        assert np.hypot(nr - r, nc - c) == pytest.approx(np.hypot(table[0, r, c] - r, table[1, r, c] - c))
    assert grid._nearest is None                              # no table was made


def test_off_road_translation_moves_onto_the_nearest_road_cell_and_keeps_height():
    # A 4 m wide road along x at y in [0, 4), points every 2 cm, and a building at y = 10.
    xs, ys = np.meshgrid(np.arange(0, 20, 0.02), np.arange(0, 4, 0.02))
    road = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)]
    wall = np.c_[np.arange(0, 20, 0.1), np.full(200, 10.0), np.full(200, 3.0)]
    grid = RoadGrid.build(np.r_[road, wall], np.r_[np.full(len(road), ROAD), np.full(200, BUILDING)].astype(np.uint8))
    moved, was_moved = grid.move_onto_road(np.array([7.0, 9.0, 1.5]))
    assert was_moved
    assert moved[0] == pytest.approx(7.0, abs=0.05) and moved[1] == pytest.approx(4.0, abs=0.06)
    assert moved[2] == 1.5
    on_road = np.array([7.0, 2.0, 1.5])
    same, was_moved = grid.move_onto_road(on_road)
    assert not was_moved and np.array_equal(same, on_road)


def test_pose_outside_the_grid_is_clamped_then_moved():
    grid = random_grid(1)
    moved, was_moved = grid.move_onto_road(np.array([-1000.0, 1000.0, 0.0]))
    row, col, inside = grid.cell_of(moved[None, :2])
    assert inside[0] and grid.mask[row[0], col[0]]


def test_sparse_road_points_leave_no_holes_in_the_road():
    xs, ys = np.meshgrid(np.arange(0, 10, 0.2), np.arange(0, 4, 0.2))   # 20 cm spacing
    pts = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)]
    grid = RoadGrid.build(pts, np.full(len(pts), ROAD, np.uint8), fill_gaps=0.3)
    _, was_moved = grid.move_onto_road(np.array([5.05, 2.05, 0.0]))   # between four points
    assert not was_moved
    with pytest.raises(ValueError, match="no road"):
        RoadGrid.build(pts, np.full(len(pts), BUILDING, np.uint8))


def test_road_grid_round_trips_through_packed_bits_and_npz(tmp_path):
    grid = random_grid(3, shape=(13, 29))
    again = RoadGrid.from_packed(grid.origin, grid.resolution, 29, 13, grid.packed_mask())
    assert np.array_equal(again.mask, grid.mask)
    grid.save(tmp_path / "g.npz")
    loaded = RoadGrid.load(tmp_path / "g.npz")
    assert np.array_equal(loaded.mask, grid.mask) and loaded.origin == grid.origin
    np.savez(tmp_path / "bad.npz", format=np.array("something else"))
    with pytest.raises(ValueError, match="bad.npz"):
        RoadGrid.load(tmp_path / "bad.npz")
