# One map tile as served by the differential tile service.
string id
geometry_msgs/Point min
geometry_msgs/Point max
sensor_msgs/PointCloud2 cloud   # fields x, y, z (float32) and label (uint8)
