# Road prior raster (paper Sec. 4.2): which cells of a regular XY grid hold road points.
# Cell (row, col) covers x in [origin.x + col*resolution, ...), y in [origin.y + row*resolution, ...).
# The offset to the nearest road cell is derived exactly from this mask by
# dels3d_ros.core.road_prior.RoadGrid (an Euclidean distance transform), so the message
# stays at one bit per cell instead of 32.
std_msgs/Header header
float32 resolution       # metres per cell
geometry_msgs/Point origin
uint32 width             # columns (x)
uint32 height            # rows (y)
uint8[] road_bits        # row-major mask, packed 8 cells per byte, most significant bit first (numpy.packbits)
uint8[] road_classes     # class ids counted as road
