import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.semantic_map import (
    MapFormatError,
    SemanticMap,
    differential_tiles,
    estimate_point_spacing,
    nearest_tiles_first,
    read_ply,
    splat_sizes,
    split_into_tiles,
    voxel_downsample,
    write_ply,
)


def random_cloud(n=5000, seed=0, extent=100.0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform([-extent, -extent, 0], [extent, extent, 10], (n, 3)).astype(np.float32)
    labels = rng.choice(DEFAULT_TABLE.ids[1:], n).astype(np.uint8)
    labels[:50] = DEFAULT_TABLE.by_name("car-lane").id
    return xyz, labels


def test_every_point_lands_in_the_tile_whose_cell_holds_it():
    xyz, labels = random_cloud()
    tiles = split_into_tiles(xyz, labels, 25.0)
    assert sum(len(t.labels) for t in tiles.values()) == len(labels)
    for t in tiles.values():
        x0, y0, x1, y1 = t.cell_bounds(25.0)
        assert np.all((t.xyz[:, 0] >= x0) & (t.xyz[:, 0] < x1) & (t.xyz[:, 1] >= y0) & (t.xyz[:, 1] < y1))
    got = np.concatenate([np.c_[t.xyz, t.labels] for t in tiles.values()])
    want = np.c_[xyz, labels]
    assert np.array_equal(got[np.lexsort(got.T)], want[np.lexsort(want.T)])


def test_map_folder_round_trips_exactly(tmp_path):
    xyz, labels = random_cloud()
    smap = SemanticMap.from_points(xyz, labels, 40.0, camera_positions=np.zeros((1, 3)))
    smap.save(tmp_path / "m")
    loaded = SemanticMap.load(tmp_path / "m")
    assert sorted(loaded.tiles) == sorted(smap.tiles)
    for tid, t in smap.tiles.items():
        assert np.array_equal(loaded.tiles[tid].xyz, t.xyz) and np.array_equal(loaded.tiles[tid].labels, t.labels)
    assert loaded.splat_sizes == pytest.approx(smap.splat_sizes, abs=1e-6)
    assert smap.road_grid is not None and loaded.road_resolution == smap.road_resolution
    for tid in smap.tiles:                  # the road prior stored per tile, cell for cell
        a, b = smap.road_block(tid), loaded.road_block(tid)
        assert (a is None and b is None) or np.array_equal(a, b), tid
    assert {tid for tid in smap.tiles if smap.road_block(tid) is not None}
    # the whole grid made of the blocks puts an off-road position where the cloud's own grid does
    grid = smap.road_grid
    lo = np.array(grid.origin)
    for xy in np.random.default_rng(1).uniform(lo, lo + np.array(grid.mask.shape[::-1]) * grid.resolution, (40, 2)):
        t = np.array([*xy, 1.0])
        np.testing.assert_array_equal(loaded.road_grid.move_onto_road(t)[0], smap.road_grid.move_onto_road(t)[0])


def test_a_utm_sized_cloud_is_stored_relative_to_an_origin_and_keeps_its_millimetres(tmp_path):
    local, labels = random_cloud()
    utm = local.astype(np.float64) + [448_013.2371, 4_423_007.8913, 31.4159]    # easting, northing, height
    smap = SemanticMap.from_points(utm, labels, 40.0, camera_positions=utm[:1])
    assert np.any(smap.origin) and np.all(smap.origin[:2] % 40.0 == 0) and smap.origin[2] == 0
    smap.save(tmp_path / "m")
    loaded = SemanticMap.load(tmp_path / "m")
    assert np.array_equal(loaded.origin, smap.origin)
    back = np.concatenate([t.xyz.astype(np.float64) for t in loaded.tiles.values()]) + loaded.origin

    def by_position(xyz):
        return xyz[np.lexsort(np.round(xyz * 100).T)]
    assert np.abs(by_position(back) - by_position(utm)).max() < 1e-3
    # what float32 alone would have kept: tens of centimetres off at a northing of 4.4e6 m
    assert np.abs(utm.astype(np.float32).astype(np.float64) - utm).max() > 0.05
    # a SynthTown-sized map keeps the map frame where it is
    assert not np.any(SemanticMap.from_points(local, labels, 40.0).origin)


def test_point_spacing_is_measured_on_the_surfaces_and_recorded():
    spacing = 0.05
    g = np.arange(0.0, 20.0, spacing)
    xx, yy = np.meshgrid(g, g)
    # a road sampled like scan lines, dense along each line (1 cm), lines 10 cm apart: one point per 0.001 m^2
    lines = np.c_[np.repeat(np.arange(0, 20, 0.1), 2000), np.tile(np.arange(0, 20, 0.01), 200), np.zeros(400_000)]
    for xyz, want in ((np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)], spacing), (lines, np.sqrt(0.1 * 0.01))):
        labels = np.full(len(xyz), DEFAULT_TABLE.by_name("car-lane").id, np.uint8)
        got = estimate_point_spacing(split_into_tiles(xyz.astype(np.float32), labels, 10.0).values())
        assert got == pytest.approx(want, rel=0.15)
    smap = SemanticMap.from_points(*random_cloud(), 40.0)
    assert smap.point_spacing > 0 and smap.default_splat_range[1] > smap.default_splat_range[0] > 0


def test_a_map_without_the_spacing_field_loads_with_an_estimate_and_a_warning(tmp_path, caplog):
    g = np.arange(0.0, 30.0, 0.05)
    xx, yy = np.meshgrid(g, g)
    xyz = np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)].astype(np.float32)
    SemanticMap.from_points(xyz, np.full(len(xyz), 2, np.uint8), 15.0).save(tmp_path / "m")
    assert SemanticMap.load(tmp_path / "m").point_spacing == pytest.approx(0.05, rel=0.15)
    edit_yaml(tmp_path / "m", lambda d: d.pop("point_spacing"))
    with caplog.at_level("WARNING"):
        loaded = SemanticMap.load(tmp_path / "m")
    assert loaded.point_spacing == pytest.approx(0.05, rel=0.15)
    assert "no point_spacing" in caplog.text and "estimated" in caplog.text


def test_tiles_open_in_open3d_with_their_points(tmp_path):
    o3d = pytest.importorskip("open3d")
    xyz, labels = random_cloud(1000)
    write_ply(tmp_path / "t.ply", xyz, labels)
    pcd = o3d.io.read_point_cloud(str(tmp_path / "t.ply"))
    np.testing.assert_allclose(np.asarray(pcd.points), xyz, atol=1e-6)
    tpcd = o3d.t.io.read_point_cloud(str(tmp_path / "t.ply"))
    assert np.array_equal(tpcd.point["label"].numpy().ravel().astype(np.uint8), labels)


@settings(max_examples=60, deadline=None)
@given(st.floats(-150, 150), st.floats(-150, 150), st.floats(0, 120))
def test_tile_query_returns_exactly_the_cells_that_meet_the_disc(cx, cy, r):
    xyz, labels = random_cloud(3000, seed=2)
    smap = SemanticMap(split_into_tiles(xyz, labels, 20.0), 20.0)
    got = set(smap.tiles_in_radius((cx, cy), r))
    for tid, t in smap.tiles.items():
        x0, y0, x1, y1 = t.cell_bounds(20.0)
        # brute force: the closest point of the cell to the centre
        px, py = min(max(cx, x0), x1), min(max(cy, y0), y1)
        assert (tid in got) == (np.hypot(px - cx, py - cy) <= r)


def test_differential_tiles_as_the_centre_moves():
    xyz, labels = random_cloud(3000, seed=3)
    smap = SemanticMap(split_into_tiles(xyz, labels, 20.0), 20.0)
    held: set[str] = set()
    for cx in np.linspace(-80, 80, 9):
        new, drop = differential_tiles(smap, (cx, 0.0), 30.0, sorted(held) + ["not_a_tile"])
        want = set(smap.tiles_in_radius((cx, 0.0), 30.0))
        assert set(new) == want - held and not set(new) & held
        assert set(drop) == (held - want) | {"not_a_tile"}
        held = (held - set(drop)) | set(new)
        assert held == want


def test_nearest_tiles_first_keeps_to_the_point_budget_but_always_sends_one():
    xyz, labels = random_cloud(3000, seed=4)
    smap = SemanticMap(split_into_tiles(xyz, labels, 20.0), 20.0)
    ids = list(smap.tiles)
    everything = nearest_tiles_first(smap, ids, (0.0, 0.0))
    assert sorted(everything) == sorted(ids)
    dist = [np.hypot(*np.add(b[:2], b[2:]) / 2) for b in (smap.tiles[t].cell_bounds(20.0) for t in everything)]
    assert dist == sorted(dist)
    some = nearest_tiles_first(smap, ids, (0.0, 0.0), max_points=400)
    assert some == everything[: len(some)] and sum(len(smap.tiles[t].labels) for t in some) <= 400
    assert nearest_tiles_first(smap, ids, (0.0, 0.0), max_points=1) == everything[:1]


@pytest.mark.parametrize("center,radius", [((np.nan, 0.0), 10.0), ((0.0, 0.0), -1.0), ((0.0, 0.0), np.inf)])
def test_bad_tile_queries_are_rejected(center, radius):
    xyz, labels = random_cloud(500)
    smap = SemanticMap(split_into_tiles(xyz, labels, 20.0), 20.0)
    with pytest.raises(ValueError, match="tile query"):
        smap.tiles_in_radius(center, radius)


def test_splat_sizes_grow_with_distance_to_the_cameras_within_the_paper_range():
    near = np.c_[np.random.default_rng(0).uniform(-1, 1, (100, 2)), np.zeros(100)]
    mid, far = near + [20, 0, 0], near + [60, 0, 0]
    xyz = np.r_[near, mid, far]
    labels = np.repeat(np.array([2, 9, 15], np.uint8), 100)
    sizes = splat_sizes(xyz, labels, np.zeros((1, 3)))
    assert sizes[2] == pytest.approx(0.025) and sizes[15] == pytest.approx(0.05)
    assert 0.025 < sizes[9] < 0.05
    assert sizes[9] == pytest.approx(0.025 + 0.025 * (20 / 60), abs=1e-3)


def test_voxel_downsample_keeps_one_point_per_voxel():
    xyz, labels = random_cloud(20000)
    d_xyz, d_lab = voxel_downsample(xyz, labels, 10.0)
    keys = np.floor(d_xyz / 10.0).astype(int)
    assert len(np.unique(keys, axis=0)) == len(d_xyz) == len(np.unique(np.floor(xyz / 10.0), axis=0))
    assert len(voxel_downsample(xyz, labels, 0.0, max_points=123)[0]) == 123


# --- bad input: every error names the file and the field, and nothing is returned half-loaded ---

@pytest.fixture
def saved(tmp_path):
    xyz, labels = random_cloud(2000)
    SemanticMap.from_points(xyz, labels, 50.0).save(tmp_path / "m")
    return tmp_path / "m"


def edit_yaml(path, fn):
    doc = yaml.safe_load((path / "map.yaml").read_text())
    fn(doc)
    (path / "map.yaml").write_text(yaml.safe_dump(doc))


def test_missing_map_folder(tmp_path):
    with pytest.raises(MapFormatError, match="does not exist"):
        SemanticMap.load(tmp_path / "nope")


@pytest.mark.parametrize("edit,match", [
    (lambda d: d.update(colour="red"), r"map.yaml: unknown keys \['colour'\]"),
    (lambda d: d.update(tile_size="big"), "field tile_size: expected int/float"),
    (lambda d: d.update(tile_size=True), "field tile_size"),
    (lambda d: d.pop("tiles"), "field tiles: missing"),
    (lambda d: d["tiles"][0].update(points="many"), r"tiles\[0\]: field points"),
    (lambda d: d["tiles"][0].update(extra=1), r"tiles\[0\]: unknown keys"),
    (lambda d: d.update(version=99), "field version"),
    (lambda d: d.update(point_spacing=-1.0), "field point_spacing"),
    (lambda d: d["classes"][2].pop("road"), r"classes\[2\]"),
    (lambda d: d.update(origin=[1.0, 2.0]), "field origin: expected"),
    (lambda d: d.update(origin=["east", 0, 0]), "field origin: expected"),
])
def test_invalid_map_yaml_names_the_field(saved, edit, match):
    edit_yaml(saved, edit)
    with pytest.raises(MapFormatError, match=match):
        SemanticMap.load(saved)


def test_missing_tile_file_is_named(saved):
    doc = yaml.safe_load((saved / "map.yaml").read_text())
    (saved / doc["tiles"][1]["file"]).unlink()
    with pytest.raises(MapFormatError, match=r"\.ply: tile file missing"):
        SemanticMap.load(saved)


def test_tile_whose_point_count_disagrees_with_the_index(saved):
    edit_yaml(saved, lambda d: d["tiles"][0].update(points=d["tiles"][0]["points"] + 1))
    with pytest.raises(MapFormatError, match=r"\.ply: field points: index says"):
        SemanticMap.load(saved)


def test_tile_with_wrong_fields(saved):
    doc = yaml.safe_load((saved / "map.yaml").read_text())
    import plyfile
    v = np.zeros(doc["tiles"][0]["points"], dtype=[("x", "f8"), ("y", "f4"), ("z", "f4"), ("label", "u1")])
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")]).write(str(saved / doc["tiles"][0]["file"]))
    with pytest.raises(MapFormatError, match="field x: type float64, expected float32"):
        SemanticMap.load(saved)


@pytest.mark.parametrize("corrupt,match", [
    (lambda xyz, lab: lab.__setitem__(5, 200), "field label: ids \\[200\\]"),
    (lambda xyz, lab: xyz.__setitem__((7, 1), np.nan), "field x/y/z: 1 points have NaN"),
])
def test_bad_points_in_a_tile_are_named(saved, corrupt, match):
    doc = yaml.safe_load((saved / "map.yaml").read_text())
    f = saved / doc["tiles"][0]["file"]
    xyz, labels = read_ply(f)
    corrupt(xyz, labels)
    write_ply(f, xyz, labels)
    with pytest.raises(MapFormatError, match=match):
        SemanticMap.load(saved)


def test_points_outside_their_tile_are_rejected(saved):
    doc = yaml.safe_load((saved / "map.yaml").read_text())
    f = saved / doc["tiles"][0]["file"]
    xyz, labels = read_ply(f)
    xyz[0, 0] += 500.0
    write_ply(f, xyz, labels)
    with pytest.raises(MapFormatError, match="outside tile"):
        SemanticMap.load(saved)
