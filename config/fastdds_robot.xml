<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for nodes spread over several hosts (robot computer + offboard perception box):
  a 32 MB shared-memory segment for large images between processes on the same host, plus UDPv4 on
  every interface so that other hosts are reached. Discovery follows ROS's defaults
  (ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_STATIC_PEERS).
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
</profiles>
