map_server:
  ros__parameters:
    map_path: data/synthtown-small/map
    viewer_voxel_size: 0.5
    viewer_max_points: 1000000
    tile_cache_points: 4000000   # points of the recently served tiles held in memory (about 52 MB)
