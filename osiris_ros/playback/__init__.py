"""ROS-free bag playback: reading any ROS 1 / ROS 2 bag as CDR, and the playback schedule."""
