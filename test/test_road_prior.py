import numpy as np
import pytest

from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.road_prior import RoadGrid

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


def streets(seed: int, n: int = 2000) -> np.ndarray:
    """Road cells (col, row) of a few streets, sparse (one cell in three), crossing block edges at odd places."""
    rng = np.random.default_rng(seed)
    cells = []
    for _ in range(4):
        r, c = rng.integers(-150, 250, 2)
        cells.append(np.c_[np.arange(-200, 300, 3), np.full(167, r)])
        cells.append(np.c_[np.full(167, c), np.arange(-200, 300, 3)])
    cells.append(rng.integers(-200, 300, (n, 2)))
    return np.concatenate(cells)


@pytest.mark.parametrize("seed", range(3))
def test_a_block_closed_over_its_neighbours_cells_is_the_whole_grids_block(seed):
    from dels3d_ros.core.map.road_prior import closed_block

    cells = streets(seed)
    whole = RoadGrid.from_cells(cells, 0.05).blocks(64)
    for block, mask in whole.items():
        near = cells[np.all(np.abs(cells // 64 - block) <= 1, axis=1)]
        np.testing.assert_array_equal(closed_block(block, near, 64, 0.05), mask, err_msg=str(block))


def test_the_road_of_the_blocks_held_moves_a_pose_as_the_whole_grid_does():
    from dels3d_ros.core.map.road_prior import RoadBlocks

    grid = RoadGrid.from_cells(streets(4), 0.05)
    held = RoadBlocks(64, 0.05)
    for block, mask in grid.blocks(64).items():
        held.add(block, mask)
    rng = np.random.default_rng(0)
    lo = np.array(grid.origin)
    for xy in rng.uniform(lo, lo + np.array(grid.mask.shape[::-1]) * 0.05, (200, 2)):
        t = np.array([*xy, 1.5])
        np.testing.assert_array_equal(held.move_onto_road(t)[0], grid.move_onto_road(t)[0])
    empty = RoadBlocks(64, 0.05)
    assert empty.move_onto_road(np.array([1.0, 2.0, 3.0]))[1] is False


def test_an_older_maps_road_raster_is_cut_into_tiles_by_map_upgrade(tmp_path):
    import yaml

    from dels3d_ros.core.map.semantic_map import SemanticMap, upgrade_road_prior

    rng = np.random.default_rng(5)
    xy = np.concatenate([np.c_[rng.uniform(0, 90, 20000), rng.uniform(10, 14, 20000)],
                         np.c_[rng.uniform(40, 44, 8000), rng.uniform(0, 60, 8000)]])
    xyz = np.c_[xy, np.zeros(len(xy))]
    smap = SemanticMap.from_points(xyz, np.full(len(xyz), ROAD, np.uint8), 20.0)
    smap.save(tmp_path / "m")
    old = tmp_path / "m"                         # as maps were written before: one raster, no per-tile files
    doc = yaml.safe_load((old / "map.yaml").read_text())
    for entry in doc["tiles"]:
        if entry.pop("road", None):
            (old / "tiles" / f"{entry['id']}.road.npy").unlink()
    doc.pop("road_resolution")
    doc["road_grid"] = "road_grid.npz"
    smap.road_grid.save(old / "road_grid.npz")
    (old / "map.yaml").write_text(yaml.safe_dump(doc))
    as_is = SemanticMap.load(old)                # still loads
    assert np.array_equal(as_is.road_grid.mask, smap.road_grid.mask)
    assert upgrade_road_prior(old) == sum(smap.road_block(t) is not None for t in smap.tiles) > 0
    assert not (old / "road_grid.npz").exists() and upgrade_road_prior(old) is None
    upgraded = SemanticMap.load(old)
    for tid in smap.tiles:
        a, b = smap.road_block(tid), upgraded.road_block(tid)
        assert (a is None and b is None) or np.array_equal(a, b), tid
