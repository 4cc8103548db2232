"""ROS message <-> numpy conversions, for rclpy messages and rosbags-deserialised messages alike."""
