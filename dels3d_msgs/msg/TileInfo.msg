# One tile of the map: a square cell of the XY grid and the points that fall in it.
string id
geometry_msgs/Point min  # bounds of the tile's cell (x, y) and of its points (z)
geometry_msgs/Point max
uint64 num_points
