# Description of the loaded semantic map (latched by map_server).
std_msgs/Header header   # frame_id is the map frame
string map_path
ClassInfo[] classes
float64 tile_size        # metres, edge of the square XY tile cells
float32 point_spacing    # metres, median nearest-neighbour distance of the map points; 0 if unknown
float64 road_resolution  # metres of a road prior cell (each MapTile carries its cells); 0: no road prior
TileInfo[] tiles
geometry_msgs/Point min  # bounds of all points
geometry_msgs/Point max
geometry_msgs/Point origin   # the map frame's origin in the frame it was surveyed in (UTM/ENU), m; 0: the same
uint64 num_points        # points in the full map
uint64 num_points_published   # points in the downsampled viewer cloud
