"""Level of detail: tiles are stored cell by cell in random order, so a cell's prefix is an even subsample."""

import numpy as np

from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.map.lod import LOD_CELL, cell_keys, lod_cells, lod_order
from dels3d_ros.core.map.semantic_map import SemanticMap, split_into_tiles
from dels3d_ros.core.render.renderer import LabelRenderer


def test_tiles_are_stored_in_lod_order_with_the_same_points(tiny_dataset):
    smap = SemanticMap.load(Dataset.load(tiny_dataset).map_path)
    xyz, labels = smap.points()
    tiles = split_into_tiles(xyz, labels, smap.tile_size)
    assert all(lod_cells(t.xyz)[0] is None for t in tiles.values())     # nothing left to sort
    got = np.concatenate([np.c_[t.xyz, t.labels] for t in tiles.values()])
    want = np.c_[xyz, labels].astype(np.float32)
    assert np.array_equal(np.unique(got, axis=0), np.unique(want, axis=0))


def test_every_prefix_of_a_cell_covers_the_whole_cell_evenly():
    g = np.arange(0.0, LOD_CELL, 0.02)
    xyz = np.stack(np.meshgrid(g, g, [0.0]), -1).reshape(-1, 3).astype(np.float32)   # one cell, in scan order
    xyz = xyz[lod_order(xyz)]
    order, first, count = lod_cells(xyz)
    assert order is None and first.tolist() == [0] and count.tolist() == [len(xyz)]
    for n in (len(xyz) // 256, len(xyz) // 37, len(xyz) // 4, len(xyz) // 2):
        head = xyz[:n]
        quadrant = (head[:, 0] >= LOD_CELL / 2) * 2 + (head[:, 1] >= LOD_CELL / 2)
        share = np.bincount(quadrant, minlength=4) / n
        assert np.all(np.abs(share - 0.25) < 0.08), (n, share)    # a scan-order prefix would fill one strip


def test_a_map_saved_without_point_order_is_put_in_lod_order_when_loaded(tmp_path):
    import yaml

    g = np.arange(0.0, 8.0, 0.05)
    xyz = np.stack(np.meshgrid(g, g, [0.0]), -1).reshape(-1, 3).astype(np.float32)
    smap = SemanticMap.from_points(xyz, np.full(len(xyz), 2, np.uint8), tile_size=40.0)
    tile = next(iter(smap.tiles.values()))
    tile.xyz[:] = np.sort(tile.xyz.view("f4,f4,f4"), axis=0, order=["f0", "f1"]).view(np.float32).reshape(-1, 3)
    smap.save(tmp_path / "m")
    meta = tmp_path / "m" / "map.yaml"
    doc = yaml.safe_load(meta.read_text())
    assert doc["point_order"] == "lod"
    assert lod_cells(SemanticMap.load(tmp_path / "m").tiles[tile.id].xyz)[0] is not None   # trusted as written
    del doc["point_order"]                                                   # a map from another tool
    meta.write_text(yaml.safe_dump(doc))
    loaded = SemanticMap.load(tmp_path / "m").tiles[tile.id].xyz
    assert lod_cells(loaded)[0] is None
    head = loaded[: len(loaded) // 16]                                      # a prefix spans its cell
    assert np.ptp(head[:, 0]) > 3.5 and np.ptp(head[:, 1]) > 3.5


def test_a_tile_from_elsewhere_is_put_in_lod_order():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 40, (20000, 3)).astype(np.float32)
    order, first, count = lod_cells(xyz)
    keys = cell_keys(xyz[order])
    assert np.all(np.diff(keys) >= 0) and np.array_equal(np.sort(order), np.arange(len(xyz)))
    assert count.sum() == len(xyz) and len(first) == len(np.unique(keys))


def test_level_of_detail_keeps_what_the_camera_sees(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    renderer = LabelRenderer.for_map(SemanticMap.load(ds.map_path))
    r = ds.rounds["round_02"]
    try:
        for k in (3, 17, 28):
            full = renderer.render(r.poses[k], ds.camera)
            lod = renderer.render(r.poses[k], ds.camera, lod_pixels=8.0)
            both = (full.labels > 0) & (lod.labels > 0)
            assert lod.coverage > 0.9 * full.coverage
            assert (full.labels[both] == lod.labels[both]).mean() > 0.85     # larger far splats hide some detail
    finally:
        renderer.release()
