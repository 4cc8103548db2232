<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for one machine (tests, bag replay, all nodes on the robot's computer):
  a 32 MB shared-memory segment so that 720p stereo fits without fragmentation, plus UDPv4 on
  127.0.0.1 only for discovery and as fallback. Nothing leaves the machine.
  Use: export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix osiris_ros)/share/osiris_ros/config/fastdds_localhost.xml
  For nodes spread over several hosts use fastdds_robot.xml instead.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>osiris_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>osiris_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="osiris_localhost" is_default_profile="true">
    <rtps>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>osiris_shm</transport_id>
        <transport_id>osiris_udp_loopback</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
