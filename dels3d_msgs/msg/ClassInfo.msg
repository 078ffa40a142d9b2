# One row of the semantic class table (dels3d_ros/core/labels.py).
uint8 id
string name
uint8[3] color           # RGB used by colourised label maps
bool is_static           # false for movers (cars, people...): never part of the map
bool is_road             # counted by the road prior (paper Sec. 4.2)
float32 loss_weight      # default weight in the geometric projection loss
float32 splat_size       # world size in metres of a rendered point of this class (paper Eq. 2); 0 if unknown
