<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for nodes spread over several hosts (robot computer + offboard perception box):
  a 32 MB shared-memory segment for large images between processes on the same host, plus UDPv4 on
  every interface so that other hosts are reached. Discovery follows ROS's defaults
  (ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS).

  A keyframe crossing hosts is a burst of ~1.5 MB (two VGA images) out and ~1.3 MB back (depth +
  classes), in 64 KB UDP fragments. With the kernel's default socket buffers (212 KB) fragments are
  dropped and the reliable writer repairs them only at its next heartbeat (3 s by default): measured
  over a veth link, 28 ms added per keyframe, 418 ms p95, 45 % of the bytes sent again. So: 4 MB socket
  buffers (the kernel caps them at net.core.rmem_max / wmem_max: raise those to 4194304 with sysctl on
  the robot and the box) and a 100 ms heartbeat for reliable writers, so what is still lost (a radio
  link) is repaired within a tenth of a second. Measured with both: 0.4 ms added, 13 ms p95, nothing
  sent twice (scripts/bench_pipeline.py two-hosts figures).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>osiris_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>osiris_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="osiris_robot" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>osiris_shm</transport_id>
        <transport_id>osiris_udp</transport_id>
      </userTransports>
    </rtps>
  </participant>
  <data_writer profile_name="osiris_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
