# One map tile as served by the differential tile service.
string id
geometry_msgs/Point min
geometry_msgs/Point max
sensor_msgs/PointCloud2 cloud   # fields x, y, z (float32) and label (uint8)
# The tile's road prior cells (paper Sec. 4.2): an n x n mask, n = tile size / MapInfo.road_resolution, row-major
# from the tile's min corner (rows along y), packed 8 cells per byte, most significant bit first (numpy.packbits).
# Empty where the tile has no road. The nearest road cell is derived exactly from the masks held
# (dels3d_ros.core.road_prior), so the road prior travels at one bit per cell, with the tiles.
uint8[] road_bits
