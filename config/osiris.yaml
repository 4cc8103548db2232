# Parameters of every Osiris node (ROS 2 params-file layout).
#   ros2 run osiris_ros <node> --ros-args --params-file config/osiris.yaml
# `/**/<node>:` keys match the node under any namespace.
# Frames and mounting (DESIGN.md): world `odom`, z up; `base_link` on the ground below the camera;
# the left optical frame is camera_height above base_link, pitched down by camera_pitch_deg.
