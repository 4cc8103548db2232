# Parameters of every Osiris node (ROS 2 params-file layout), generated from the nodes' own
# declarations and then commented; `<node> --help` describes each one.
#   ros2 run osiris_ros <node> --ros-args --params-file config/osiris.yaml
# `/**/<node>:` keys match the node under any namespace.
# Frames and mounting (DESIGN.md): world `odom`, z up; `base_link` on the ground below the camera;
# the left optical frame is camera_height above base_link, pitched down by camera_pitch_deg.
# The farm profile (row spacing bounds, parallel tolerance, CORAL lambda/beta/neighbours, ...) is
# scene_graph_node's `farm` block; the plant cluster tolerance is clustering_node's.

/**/keyframe_node:
  ros__parameters:
    base_frame: base_link
    camera_height: 0.7
    camera_pitch_deg: 10.0
    camera_roll_deg: 0.0
    compressed: false
    estimate_ground: false
    keyframe_rotation_deg: 12.0
    keyframe_tracked_ratio: 0.5
    keyframe_translation_m: 0.4
    left_info_topic: /zed/zed_node/left/camera_info
    left_topic: /zed/zed_node/left/image_rect_color
    local_map_keyframes: 5
    max_depth_baselines: 50.0
    odom_frame: odom
    odometry_source: vo
    odometry_tolerance_ms: 50.0
    odometry_topic: /zed/zed_node/odom
    orb_fast_threshold: 12
    orb_features: 1200
    output_prefix: /osiris
    reliable_sensors: false
    right_info_topic: /zed/zed_node/right/camera_info
    right_topic: /zed/zed_node/right/image_rect_color
    sync_tolerance_ms: 5.0
/**/depth_node:
  ros__parameters:
    backend: sgbm
    block_size: 5
    max_depth: 10.0
    max_pending_keyframes: 10
    min_depth: 0.5
    topic_left: /osiris/keyframe/left/image_rect
    topic_left_camera_info: /osiris/keyframe/left/camera_info
    topic_out: /osiris/keyframe/depth
    topic_right: /osiris/keyframe/right/image_rect
    topic_right_camera_info: /osiris/keyframe/right/camera_info
    uniqueness: 10
/**/segmentation_node:
  ros__parameters:
    backend: ground_truth
    farm_dir: ''  # the simulated run's farm model (OUT/farm), ground_truth backend
    max_pending_keyframes: 10
    topic_left_camera_info: /osiris/keyframe/left/camera_info
    topic_out: /osiris/keyframe/semantics
    topic_pose: /osiris/keyframe/pose
/**/mapping_node:
  ros__parameters:
    frame_id: odom
    max_depth: 10.0
    max_pending_keyframes: 10
    stride: 2
    topic_depth: /osiris/keyframe/depth
    topic_left_camera_info: /osiris/keyframe/left/camera_info
    topic_places: /osiris/places
    topic_pose: /osiris/keyframe/pose
    topic_semantics: /osiris/keyframe/semantics
    topic_vertices: /osiris/mesh/updated_vertices
    voxel_size: 0.05
/**/clustering_node:
  ros__parameters:
    cluster_tolerance: 0.22
    ground_cell: 0.5
    ground_labels:
    - 1
    - 2
    - 7
    ground_search_radius: 5.0
    height_map_resolution: 0.1
    input_topic: /osiris/mesh/updated_vertices
    max_cluster_size: 1000000
    min_cluster_size: 40
    output_topic: /osiris/objects
    plant_separation: 0.35
    produce_labels:
    - 3
    - 4
/**/scene_graph_node:
  ros__parameters:
    frame_id: odom
    graph_topic: /osiris/scene_graph
    join_timeout: 1.0
    markers_topic: /osiris/scene_graph/markers
    objects_topic: /osiris/objects
    places_topic: /osiris/places
    reason_every: 1
    save_path: ''
    farm:
      coral_beta: 1.0
      coral_lambda: 0.2
      coral_neighbours: 6
      line_gap: 5.0
      line_tolerance: 0.3
      min_line_plants: 4
      min_row_overlap: 0.3
      parallel_tolerance_deg: 5.0
      row_spacing_max: 4.0
      row_spacing_min: 0.5
      section_plant_spacing_change: 0.5
      section_spacing_change: 0.25
      seed: 0
/**/bag_player:
  ros__parameters:
    bag: ''                    # path of the bag (directory, .db3, .mcap or ROS 1 .bag)
    rate: 1.0                  # 0 = as fast as possible
    start_offset: 0.0          # s
    duration: 0.0              # s, 0 = whole bag
    loop: false
    remap: []                  # ["from:=to", ...]
    publish_clock: false
    lockstep: false
    lockstep_topic: /osiris/odometry
    lockstep_type: nav_msgs/msg/Odometry
    lockstep_trigger_topic: '' # '' = first image topic by name (left)
    lockstep_timeout: 10.0     # s
    reliable: true
    queue_depth: 10
    wait_for_subscribers: 0.0  # s
    wait_topics: []            # [] = the bag's camera topics (+ /clock, + ack publisher in lock-step)
    exit_on_end: true
