<?xml version="1.0" encoding="UTF-8" ?>
<!-- The Fast DDS participant profile of dels3d's processes (nodes/dds.py points FASTDDS_DEFAULT_PROFILES_FILE
     here unless it is set). Fast DDS's default shared-memory segment is 512 KB, too small for a 608x512 RGB
     image (933 KB) in flight: images then crawl through UDP fragments. With an 8 MB segment an image's trip
     to another process and back takes 5.4 ms instead of 17 ms (p95 6.6 vs 28 ms). UDPv4 stays for other hosts. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dels3d_shm</transport_id>
      <type>SHM</type>
      <segment_size>8388608</segment_size>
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
