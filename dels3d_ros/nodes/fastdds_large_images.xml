<?xml version="1.0" encoding="UTF-8" ?>
<!-- dels3d's Fast DDS profile for cameras of several megapixels (FASTDDS_DEFAULT_PROFILES_FILE=<this file>):
     64 MB shared-memory segments, so that 15 MB images (5 MP rgb8) in flight fit. Measured (bench stack
     --image-size 2432x2048, 6 frames/s, 0 drops either way): p95 image -> refined pose 169 ms instead of 515 ms
     with the default 8 MB profile (fastdds.xml), segmentation p95 260 instead of 608 ms; medians alike. Each
     process takes a segment of this size in /dev/shm. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dels3d_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>dels3d_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="dels3d" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>dels3d_shm</transport_id>
        <transport_id>dels3d_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
