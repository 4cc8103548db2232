# Parameters of every Osiris node (ROS 2 params-file layout), GENERATED from the nodes' declarations
# (the stages' config dataclasses): regenerate with `python -m osiris_ros.nodes.params_file >
# config/osiris.yaml` instead of editing by hand. `<node> --help` describes each node.
#   ros2 run osiris_ros <node> --ros-args --params-file config/osiris.yaml
# `/**/<node>:` keys match the node under any namespace; topic names are relative (`-r __ns:=/husky1`
# moves the whole pipeline), and a stream has the same `topics.<stream>` name in every node.
# Frames and mounting: world `odom`, z up; `base_link` on the ground below the camera; the left
# optical frame is mount.camera_height above base_link, pitched down by mount.camera_pitch_deg.
# The farm profile (row spacing bounds, parallel tolerance, CORAL lambda/beta/neighbours, ...) is
# scene_graph_node's `farm` block; the plant cluster tolerance is clustering_node's.

/**/keyframe_node:
  ros__parameters:
    compressed: false  # subscribe to CompressedImage <topic>/compressed
    reliable_sensors: false  # RELIABLE sensor QoS (lock-step bag replay)
    odometry_source: vo  # ego-motion: our stereo VO, an odometry topic, or VO with that topic (wheel odometry) as its motion prior and fallback while vision fails (one of ['vo', 'topic', 'vo+topic'])
    odom_frame: odom  # world frame of the odometry
    base_frame: base_link  # robot frame of the odometry
    sync_tolerance_ms: 5.0  # ms; left and right image stamps paired within it (a number >= 0)
    odometry_tolerance_ms: 50.0  # ms; stamp tolerance of the external odometry (a number >= 0)
    catch_up_lag_ms: 150.0  # ms; a frame the VO reaches this much later than it could (a busy CPU) is tracked by optical flow alone when it makes no keyframe, so the VO catches up instead of dropping frames (0 = never; never with reliable_sensors, a replay that drops nothing) (a number >= 0)
    views:
      min_translation_m: 0.2  # m; camera travel since the last keyframe or view that makes a frame a view for the mapping (0 = keyframes only) (a number >= 0)
      min_rotation_deg: 6.0  # deg; camera rotation since the last keyframe or view (a number >= 0 and <= 180)
      wait_for_pipeline: true  # live: a view goes out only once the pipeline finished the last keyframe or view (topics.pipeline_done, when something publishes it), so views use idle CPU and never queue up
    topics:
      left_image: zed/zed_node/left/image_rect_color  # topic: left rectified image (+ /compressed when compressed)
      right_image: zed/zed_node/right/image_rect_color  # topic: right rectified image (+ /compressed when compressed)
      left_camera_info: zed/zed_node/left/camera_info  # topic: left CameraInfo
      right_camera_info: zed/zed_node/right/camera_info  # topic: right CameraInfo (baseline from its P)
      external_odometry: zed/zed_node/odom  # topic: ego-motion source when odometry_source = topic
      imu: zed/zed_node/imu/data  # topic: IMU, specific force with gravity (optional): the VO's roll/pitch reference
      odometry: osiris/odometry  # topic: output: odometry of base_link in odom, every frame
      keyframe_left_image: osiris/keyframe/left/image_rect  # topic: output: left keyframe image
      keyframe_right_image: osiris/keyframe/right/image_rect  # topic: output: right keyframe image
      keyframe_left_camera_info: osiris/keyframe/left/camera_info  # topic: output: left keyframe CameraInfo
      keyframe_right_camera_info: osiris/keyframe/right/camera_info  # topic: output: right keyframe CameraInfo
      keyframe_pose: osiris/keyframe/pose  # topic: output: keyframe pose (left optical frame in odom)
      pipeline_done: osiris/scene_graph/updated  # topic: stamp of each keyframe bundle the whole pipeline finished (views wait for it when live)
    features:
      n_features: 1200  # ORB keypoints kept per image after bucketing (an integer >= 1)
      scale_factor: 1.2  # pyramid scale between ORB levels (a number > 1 and <= 2)
      n_levels: 4  # ORB pyramid levels (an integer >= 1 and <= 16)
      fast_threshold: 12  # FAST intensity threshold, grey levels (an integer >= 1 and <= 255)
      grid_cols: 14  # bucketing cells across the image width (square cells) (an integer >= 1)
      oversample: 2.0  # detected / kept keypoints before bucketing (a number >= 1)
      min_fast_threshold: 5  # FAST threshold of the low-texture refill pass, grey levels (an integer >= 1 and <= 255)
      refill_fraction: 0.25  # cells with fewer keypoints than this share of theirs are refilled (0 = never) (a number >= 0 and <= 1)
    stereo:
      row_band_px: 1.5  # px; epipolar band half-width at octave 0 (a number >= 0)
      max_hamming: 60  # ORB descriptor distance accepted (of 256 bits) (an integer >= 0 and <= 256)
      ratio: 0.85  # Lowe ratio best / second best in the band (a number > 0 and <= 1)
      min_depth: 0.3  # m; nearest stereo point (a number > 0)
      min_disparity_px: 3.0  # px; farthest stereo point, by its disparity (a number >= 0)
      max_depth_m: 0.0  # m; optional metric cut of far stereo points (0 = none) (a number >= 0)
      patch_half: 5  # px; SAD patch half size at level 0 (an integer >= 1)
      search_half: 3  # px; sub-pixel search half range around the ORB match (an integer >= 0)
      max_patch_residual: 0.6  # stereo patch residual relative to the patch contrast (0 = identical) (a number > 0)
      min_patch_contrast: 1.5  # grey levels; flatter patches are not matched (a number >= 0)
      direct_search_below: 150  # stereo points under which the row search runs (0: never) (an integer >= 0)
      direct_max_disparity_px: 128.0  # px; widest disparity of the row search (a number >= 1)
      direct_min_ncc: 0.9  # least normalised correlation of a row-search match (a number >= 0 and <= 1)
      direct_ncc_margin: 0.05  # a second peak this close to the best: ambiguous (a number >= 0 and <= 1)
    tracking:
      search_radius_px: 20.0  # px; projection-guided search radius (a number > 0)
      refine_radius_px: 5.0  # px; search radius of the pass with the estimated pose (a number >= 0)
      max_candidates: 8  # nearest keypoints examined per projected map point (an integer >= 1)
      max_hamming: 64  # ORB descriptor distance accepted (of 256 bits) (an integer >= 0 and <= 256)
      ratio: 0.9  # Lowe ratio between the two best candidates (a number > 0 and <= 1)
      reproj_px: 2.0  # px; inlier reprojection error at octave 0 (a number > 0)
      ransac_iterations: 100  # PnP RANSAC iterations (an integer >= 1)
      min_inliers: 25  # fewer PnP inliers = tracking lost (an integer >= 3)
      min_matches_guided: 40  # below it the guided search falls back to global matching (an integer >= 0)
    keyframes:
      min_translation_m: 0.4  # m; camera travel since the last keyframe that makes one (a number >= 0)
      min_rotation_deg: 12.0  # deg; camera rotation since the last keyframe (a number >= 0 and <= 180)
      min_tracked_ratio: 0.5  # tracked now / tracked just after the last keyframe, below it a keyframe (a number >= 0 and <= 1)
    mount:
      camera_height: 0.7  # m; left camera above the ground (a number > 0 and <= 10)
      camera_pitch_deg: 10.0  # deg; positive = looking down (a number >= -90 and <= 90)
      camera_roll_deg: 0.0  # deg about the forward axis (a number >= -90 and <= 90)
      estimate_ground: false  # replace height/pitch/roll by a ground-plane fit at start
      ground_ransac_threshold: 0.03  # m; ground-plane inlier distance (a number > 0)
      ground_max_tilt_deg: 30.0  # deg; plane normal within this of the nominal up (a number >= 0 and <= 90)
    flow:
      window_px: 21  # px; Lucas-Kanade window (an integer >= 3)
      pyramid_levels: 4  # LK pyramid levels (4 follow shifts of ~2^4 half-windows) (an integer >= 0 and <= 8)
      max_fb_error_px: 1.0  # px; forward-backward flow error accepted (a number > 0)
      reproj_px: 2.0  # px; PnP RANSAC inlier threshold of the flow pose (a number > 0)
      min_inliers: 20  # fewer PnP inliers: no flow pose (an integer >= 4)
      max_points: 400  # previous-frame points followed (evenly subsampled) (an integer >= 1)
      track_frames: false  # a frame that makes no keyframe takes its pose from the flow alone (no ORB on it): about 40 % less VO CPU; off by default (keyframes then fall elsewhere, see flow.py)
      track_min_inliers: 60  # PnP inliers a frame tracked by flow alone needs; fewer: ORB tracking against the map (an integer >= 4)
      track_levels: 2  # LK pyramid levels when the flow starts at the predicted projections (a few px off) (an integer >= 0 and <= 8)
    ba:
      enabled: true  # run the local bundle adjustment at each keyframe
      window_keyframes: 5  # keyframes of the sliding window (the oldest is fixed) (an integer >= 2)
      max_evaluations: 5  # Levenberg-Marquardt iterations per run (an integer >= 1)
      huber_px: 2.0  # px; Huber threshold of the reprojection error (a number > 0)
      planar_prior: false  # ground robot: keep the base's roll, pitch and height (weak prior)
      planar_sigma_deg: 2.0  # deg; roll/pitch tolerance of that prior (a number > 0)
      planar_sigma_m: 0.05  # m; height tolerance of the planar prior (a number > 0)
    imu:
      enabled: true  # use the IMU's gravity as a roll/pitch prior when IMU samples come
      rotation_rpy_deg: [0.0, 0.0, 0.0]  # deg; roll, pitch, yaw of the IMU frame in the left camera frame (x forward, y left, z up: zed_left_camera_frame); ZED 2i: 0 0 0 (zed_imu_link is aligned with it to a fraction of a degree)
      window_s: 1.0  # s of IMU samples before a keyframe in its gravity direction (a number >= 0.1 and <= 5)
      accel_noise_density: 0.0015  # m/s^2/sqrt(Hz); accelerometer white noise (ZED 2i class MEMS: ~150 ug/sqrt(Hz)) (a number >= 0)
      acceleration_sigma: 0.05  # m/s^2; the robot's acceleration left after removing the VO's (its position noise over the window): with the noise, sets the prior's weight (a number > 0)
      huber_sigmas: 2.0  # Huber threshold of the gravity prior, in its sigmas (a number > 0)
      max_gap_s: 0.05  # s; a larger gap between IMU samples leaves the keyframe without prior (a number > 0)
      max_force_error: 1.0  # m/s^2; a window whose gravity magnitude is this far from 9.81 is not used (bumps, bad IMU) (a number > 0)
      init_keyframes: 3  # keyframes whose gravity, averaged, fixes it in the VO world (an integer >= 1)
    local_map_keyframes: 5  # keyframes whose points form the local map (an integer >= 1)
    min_stereo_points: 30  # stereo points a keyframe (or a re-initialised map) needs (an integer >= 1)
    constant_velocity: true  # predict with the last inter-frame motion (without odometry)
    max_dead_reckoning_s: 1.0  # s; constant-velocity prediction while lost, then the pose holds (a number >= 0)
/**/depth_node:
  ros__parameters:
    backend: sgbm  # depth backend (one of ['sgbm', 'onnx', 'ground_truth'])
    farm_dir: ''  # simulated farm directory (farm model), ground_truth backend
    reliable_truth: false  # RELIABLE QoS on ground_truth/odom (lock-step bag replay; the ground_truth backend)
    keyframes:
      max_pending: 50  # incomplete keyframes held at most (oldest dropped first) (an integer >= 1)
      max_wait: 30.0  # s a keyframe waits for its missing parts (and CameraInfo) before it is dropped (a number >= 0)
      starve_after: 10  # keyframes without a message on an input before one 'starved' warning (0 = off) (an integer >= 0)
    topics:
      keyframe_left_image: osiris/keyframe/left/image_rect  # topic: left keyframe image (sgbm, onnx)
      keyframe_right_image: osiris/keyframe/right/image_rect  # topic: right keyframe image (sgbm, onnx)
      keyframe_left_camera_info: osiris/keyframe/left/camera_info  # topic: left keyframe CameraInfo
      keyframe_right_camera_info: osiris/keyframe/right/camera_info  # topic: right keyframe CameraInfo (sgbm)
      keyframe_pose: osiris/keyframe/pose  # topic: keyframe pose (ground_truth; sgbm with multiview)
      ground_truth_odometry: ground_truth/odom  # topic: the simulator's true odometry, odom -> base (ground_truth)
      keyframe_depth: osiris/keyframe/depth  # topic: output: depth image, 32FC1 metres
      keyframe_depth_confidence: osiris/keyframe/depth/confidence  # topic: output: sgbm confidence, 32FC1 in [0, 1] (empty = off)
    min_depth: 0.7  # m; nearest depth, sets the disparity search range (a number > 0)
    max_depth: 10.0  # m; farther depth is unknown (NaN) (a number > 0)
    block_size: 5  # px; SGBM matching window (odd) (an integer >= 1 and <= 51)
    uniqueness: 10  # %; SGBM uniqueness ratio (an integer >= 0 and <= 100)
    min_disparity_px: 1.0  # px; smaller disparities are unknown (a number >= 0)
    lr_tolerance_px: 1.0  # px; left-right consistency tolerance (a number > 0)
    lr_check: mirrored  # left-right check: a mirrored second SGBM pass, or the occlusion ordering of the left disparities (half the matching cost, a little less accurate) (one of ['mirrored', 'ordering'])
    discontinuity_jump: 0.1  # relative disparity (= depth) jump between neighbours that marks a silhouette (a number > 0)
    discontinuity_radius_px: -1  # px invalidated around silhouettes (-1 = block_size // 2) (an integer >= -1)
    speckle_rel_range: 0.05  # relative depth range within one speckle region (a number > 0)
    speckle_max_area: 0.0005  # share of the image; smaller regions are removed (0 = off) (a number >= 0 and < 1)
    noise_grey: 2.0  # grey levels; image noise of the confidence's texture term (a number >= 0)
    min_confidence: 0.0  # pixels of lower confidence are unknown (a number >= 0 and <= 1)
    disparity_noise_px: 0.25  # px; sub-pixel matching noise (floor of the ranges above) (a number > 0)
    max_depth_error: 0.6  # m; farther than where the expected depth error reaches this is unknown (a number > 0)
    onnx:
      model: ''  # ONNX depth model file (depth_node: empty = models/depth_pydnet.onnx)
      output: ''  # what the model outputs (empty: its card or metadata) (one of ['', 'depth', 'inverse_depth', 'disparity_share', 'relative_inverse_depth'])
      fit: ''  # per-keyframe fit to sparse stereo matches (empty: its card or metadata) (one of ['', 'auto', 'none', 'scale', 'scale_shift'])
      input_size: [0, 0]  # px (W, H) of a dynamic-size model (0, 0: card/metadata) (a list, each an integer >= 0)
      normalize_mean: []  # RGB mean subtracted after /255 (empty: card or none)
      normalize_std: []  # RGB std divided by after the mean (empty: card or none)
      threads: 1  # onnxruntime intra-op threads (an integer >= 1)
      min_depth: 0.5  # m; nearer depth is unknown (a number > 0)
      max_depth: 10.0  # m; farther depth is unknown (a number > 0)
      min_matches: 20  # stereo matches a keyframe needs for its own fit (an integer >= 3)
      fit_corners: 400  # corners of the left image tracked into the right one for the fit (an integer >= 3)
    multiview:
      enabled: false  # fill far stereo depth by a plane sweep over the previous keyframes (sgbm backend; needs the keyframe pose)
      min_depth: 4.0  # m; near end of the sweep (where stereo becomes coarse) (a number > 0)
      max_depth: 10.0  # m; far end of the sweep (a number > 0)
      sweep_to: 20.0  # m; the planes end here, beyond max_depth, so that a farther surface wins a plane outside the band (a number > 0)
      sweep_from: 2.5  # m; the planes start here, nearer than min_depth, so that a nearer surface wins a plane outside the band (unknown) instead of a wrong one in it (a number > 0)
      views: 2  # previous keyframes matched against (an integer >= 1)
      best_views: 1  # the matching cost of a pixel is the mean of its best views' (occlusion) (an integer >= 1)
      min_baseline: 0.2  # m; nearer previous keyframes are not used (a number >= 0)
      max_baseline: 2.5  # m; farther previous keyframes are not used (a number > 0)
      scale: 0.5  # image scale of the sweep (a number > 0 and <= 1)
      window: 5  # px at the sweep's scale; ZNCC window (odd) (an integer >= 3 and <= 31)
      plane_step_px: 1.0  # px; largest image step between neighbouring depth planes (a number > 0)
      max_planes: 48  # depth planes at most (an integer >= 3)
      min_parallax_px: 4.0  # px; a view moving the pixel less over the band does not vote (a number >= 0)
      min_ncc: 0.75  # lowest ZNCC of a match (a number >= -1 and <= 1)
      uniqueness: 0.2  # next-best cost (outside the winner's neighbours) must exceed the best by this share (a number >= 0)
      noise_grey: 2.0  # grey levels; image noise of the texture test (a number >= 0)
      min_texture: 0.5  # var / (var + noise^2) of every 3x3 patch of the reference window at least (a number >= 0 and <= 1)
      matching_noise_px: 0.5  # px; sub-pixel matching noise (expected error) (a number > 0)
      max_depth_error: 0.6  # m; pixels whose expected depth error exceeds this are unknown (a number > 0)
      occluder_jump: 0.15  # relative; a stereo pixel this much nearer within the window drops a swept pixel (a number >= 0)
/**/segmentation_node:
  ros__parameters:
    backend: learned  # segmentation backend (one of ['learned', 'vegetation', 'grounded', 'ground_truth'])
    prompts: [blueberry bush, grapevine, ripe berries, dirt track, trellis post, bare soil, grass, sky]  # the user's words for the classes to label; each must match a class
    produce: [blueberry bush, grapevine, ripe berries]  # prompts whose class is produce (plant objects)
    traversable: [dirt track, grass]  # prompts whose class is drivable ground
    threads: 1  # onnxruntime intra-op threads (an integer >= 1)
    model: ''  # learned: ONNX U-Net with its model card ('' = models/segmentation_unet.onnx)
    farm_dir: ''  # ground_truth: the simulated run's farm model (OUT/farm)
    grounding_model: ''  # grounded: Grounding DINO ONNX export
    sam_encoder: ''  # grounded: SAM image encoder ONNX
    sam_decoder: ''  # grounded: SAM mask decoder ONNX
    grounding_vocab: ''  # grounded: BERT vocab.txt of the text tower ('' = the shipped one)
    box_threshold: 0.35  # grounded: minimum box score (a number >= 0 and <= 1)
    text_threshold: 0.25  # grounded: minimum token score of a box's phrase (a number >= 0 and <= 1)
    ground_tolerance: 0.15  # vegetation: m above the RANSAC ground plane still ground (a number > 0)
    min_exg: 0.03  # vegetation: floor of the Otsu excess-green threshold (a number >= -1 and <= 2)
    max_range: 20.0  # vegetation: m; farther depth is not used (a number > 0)
    reliable_truth: false  # RELIABLE QoS on ground_truth/odom (lock-step bag replay; the ground_truth backend)
    keyframes:
      max_pending: 50  # incomplete keyframes held at most (oldest dropped first) (an integer >= 1)
      max_wait: 30.0  # s a keyframe waits for its missing parts (and CameraInfo) before it is dropped (a number >= 0)
      starve_after: 10  # keyframes without a message on an input before one 'starved' warning (0 = off) (an integer >= 0)
    topics:
      keyframe_left_image: osiris/keyframe/left/image_rect  # topic: left keyframe image (all but ground_truth)
      keyframe_depth: osiris/keyframe/depth  # topic: keyframe depth (vegetation)
      keyframe_pose: osiris/keyframe/pose  # topic: keyframe pose (ground_truth)
      ground_truth_odometry: ground_truth/odom  # topic: the simulator's true odometry, odom -> base (ground_truth)
      keyframe_left_camera_info: osiris/keyframe/left/camera_info  # topic: left keyframe CameraInfo
      keyframe_semantics: osiris/keyframe/semantics  # topic: output: class ids, mono8
/**/mapping_node:
  ros__parameters:
    frame_id: odom  # world frame of the published vertices, mesh and places
    mesh_every: 5  # publish the active mesh Marker every n-th keyframe, when subscribed (0 = never; a Marker of 10^5 corners costs ~15 ms to serialise) (an integer >= 0)
    mesh_save_path: ''  # PLY of the whole run's mesh, written on ~/save_mesh and at shutdown ('' = none)
    keyframes:
      max_pending: 50  # incomplete keyframes held at most (oldest dropped first) (an integer >= 1)
      max_wait: 30.0  # s a keyframe waits for its missing parts (and CameraInfo) before it is dropped (a number >= 0)
      starve_after: 10  # keyframes without a message on an input before one 'starved' warning (0 = off) (an integer >= 0)
    topics:
      keyframe_depth: osiris/keyframe/depth  # topic: keyframe depth image
      keyframe_semantics: osiris/keyframe/semantics  # topic: keyframe class-id image
      keyframe_pose: osiris/keyframe/pose  # topic: keyframe pose
      keyframe_left_camera_info: osiris/keyframe/left/camera_info  # topic: left keyframe CameraInfo
      mesh_vertices: osiris/mesh/updated_vertices  # topic: output: mesh vertices updated by each keyframe
      mesh: osiris/mesh  # topic: output: the active mesh (Marker TRIANGLE_LIST)
      places: osiris/places  # topic: output: places (osiris_places/1 JSON)
    tsdf:
      voxel_size: 0.1  # m; TSDF voxel (a number > 0)
      block_resolution: 4  # voxels per block side (allocation unit) (an integer >= 2 and <= 16)
      truncation_voxels: 3.0  # voxels; truncation distance of the signed distance (a number >= 1)
      min_depth: 0.3  # m; nearer depth is not integrated (a number >= 0)
      max_depth: 8.0  # m; farther depth is not integrated (a number > 0)
      full_weight_depth: 6.0  # m; nearer observations get full weight (where stereo's expected error reaches the truncation) (a number > 0)
      weight_exponent: 1.0  # weight falls as (full_weight_depth / z)^exponent beyond (a number >= 0)
      min_weight: 1.2  # accumulated weight a voxel needs to be surface (> 1: never one keyframe) (a number >= 0)
      max_weight: 50.0  # cap of the accumulated weight (the map can still change) (a number >= 1)
      footprint_fill: 1.0  # a voxel without depth at its centre pixel reads the nearest depth within this share of its half footprint, f s / 2z px, and one hidden at its centre a surface there within a voxel of it (0: off) (a number >= 0 and <= 1)
      surface_views: 2  # an observed voxel next to one the depth points of this many keyframes fell in (footprint, not centre ray) is surface below min_weight (0: off) (an integer >= 0 and <= 255)
      edge_margin_px: 3  # px; class votes near depth/class edges are down-weighted (an integer >= 0)
      edge_vote_weight: 0.1  # vote weight near those edges (a number >= 0 and <= 1)
      depth_edge_ratio: 0.08  # local depth range / depth that marks a discontinuity (a number > 0)
      active_radius: 12.0  # m; blocks farther (horizontally) are archived (a number > 0)
      num_classes: 8  # class-vote channels (the class table's size) (an integer >= 1 and <= 255)
      initial_blocks: 4096  # blocks allocated at start (the grid grows as needed) (an integer >= 1)
    window_radius: 8.0  # m; radius of the ESDF window around the robot (a number > 0)
    vertex_move_threshold: 0.01  # m; smaller vertex moves are not republished (a number >= 0)
    build_paths: true  # build layer 2 (ESDF, GVD, path graph)
    esdf:
      step_height: 0.15  # m above the local ground: lower surface is driven over (a number >= 0)
      robot_height: 1.0  # m above the local ground: higher surface passes over the robot (a number > 0)
      ground_classes: [1, 2, 7]  # class ids of terrain (never obstacles) (a list, each an integer >= 0 and <= 255)
      traversable_classes: [2, 7]  # ground class ids a robot may drive on (a list, each an integer >= 0 and <= 255)
      ground_cell: 1.0  # m; cell of the local ground estimate (a number > 0)
      no_label_ground_quantile: 0.1  # quantile of the lowest surfaces taken as ground where no voxel has a ground class (a number >= 0 and <= 1)
      ground_gap: 0.6  # m; holes in the seen ground up to this wide are closed (a number >= 0)
      ground_label_radius: 0.5  # m; an unlabelled column takes the ground class of the nearest labelled one this near (a number >= 0)
    paths:
      vertex_min_basis: 3  # basis points of a vertex (3 in the 2D slab) (an integer >= 2)
      node_spacing: 1.5  # m; pitch of the world lattice where long edges get places (a number > 0)
      split_deviation: 0.25  # m; an edge is split where the GVD strays farther (a number > 0)
      edge_min_clearance: 0.6  # m; straight edges keep this from obstacles (as the GVD's places: no edge through a gap the GVD refuses) (a number >= 0)
      max_split_iterations: 8  # label/join/split rounds per window (an integer >= 1)
      min_component_length: 2.0  # m; shorter GVD skeleton pieces are dropped (a number >= 0)
      min_branch_length: 1.0  # m; shorter dead ends off a junction are pruned (a number >= 0)
      border_margin: 1.0  # m; the window decides a cell's GVD if its rim is farther than its obstacle by this (a number >= 0)
      match_radius: 0.5  # m; a new vertex this near a place is that place (a number > 0)
      stitch_radius: 2.5  # m; a cut end joins a frozen place this near (a number > 0)
      freespace_radius: 5.0  # m; separate components are joined by a clear straight edge this long at most (0: never) (a number >= 0)
      gvd:
        min_clearance: 0.6  # m; least distance of a GVD cell to an obstacle (a number >= 0)
        parent_l1_separation: 2  # cells; nearest obstacles closer (L1) are one basis point (an integer >= 0)
        min_separation_angle_deg: 45.0  # deg; nearest obstacles seen under a smaller angle are one basis point (a number >= 0 and <= 180)
/**/clustering_node:
  ros__parameters:
    starve_after: 10  # keyframes without mesh vertices before one 'starved' warning (0 = off) (an integer >= 0)
    topics:
      mesh_vertices: osiris/mesh/updated_vertices  # topic: mesh vertices updated by each keyframe
      keyframe_pose: osiris/keyframe/pose  # topic: keyframes, counted to say when mesh_vertices starve
      objects: osiris/objects  # topic: output: plant objects (osiris_objects/1 JSON)
    cluster_tolerance: 0.22  # m; closer vertices join one object (a number > 0)
    vertex_spacing: 0.1  # m; the mesh's voxel size (mapping_node tsdf.voxel_size) (a number > 0)
    min_plant_area: 0.1  # m²; visible surface of the smallest reported plant (a number > 0)
    min_segment_area: 0.25  # m²; least surface of a plant split off touching canopies (a number > 0)
    max_plant_area: 0.0  # m²; larger clusters are dropped (0 = no limit) (a number >= 0)
    produce_labels: [3, 4]  # class ids clustered into plants (a list, each an integer >= 0 and <= 255)
    plant_separation: 0.35  # m; least distance between plant tops (0 = no split) (a number >= 0)
    min_plant_spacing: 0.5  # m; parts of a split whose centres lie closer are one plant (0 = never joined) (a number >= 0)
    height_map_resolution: 0.1  # m; canopy height model cell (a number > 0)
    crown_smoothing: 0.1  # m; Gaussian sigma of the canopy height model (0 = none) (a number >= 0)
    ground_labels: [1, 2, 7]  # class ids of the ground (a list, each an integer >= 0 and <= 255)
    ground_cell: 0.5  # m; ground height cell (a number > 0)
    ground_search_radius: 5.0  # m; 0 = boxes not ground-anchored (a number >= 0)
/**/scene_graph_node:
  ros__parameters:
    frame_id: odom  # world frame of the graph
    save_path: ''  # file the graph is reloaded from at start and saved to ('' = none); its folder must exist
    save_every: 1  # keyframes between two saves of the graph (0 = only at shutdown) (an integer >= 0)
    join_timeout: 10.0  # s a places/objects half waits for its partner (0 = never wait) (a number >= 0)
    starve_after: 10  # keyframes without places or objects before one 'starved' warning (0 = off) (an integer >= 0)
    topics:
      places: osiris/places  # topic: places of each keyframe (osiris_places/1 JSON)
      objects: osiris/objects  # topic: plant objects of each keyframe (osiris_objects/1 JSON)
      keyframe_pose: osiris/keyframe/pose  # topic: keyframes, counted to say when places/objects starve
      scene_graph: osiris/scene_graph  # topic: output, latched: the whole graph (osiris_scene_graph/1 JSON)
      scene_graph_markers: osiris/scene_graph/markers  # topic: output, latched: RViz markers of the graph
      scene_graph_updated: osiris/scene_graph/updated  # topic: output: std_msgs/Header with the stamp of each keyframe folded in (lock-step)
    farm:
      row_spacing_min: 0.5  # Smallest distance between the two planting lines of a robot row. (a number > 0)
      row_spacing_max: 4.0  # Largest distance between the two planting lines of a robot row. (a number > 0)
      parallel_tolerance_deg: 5.0  # Largest angle between two planting lines of one row (t_parallel of III-F). (a number >= 0 and <= 90)
      line_tolerance: 0.0  # Largest distance of a plant from its planting line's axis (the CORAL outlier cost); 0 = measured: tolerance_sigmas x the plants' robust scatter about their lines. (a number >= 0)
      tolerance_sigmas: 3.0  # The measured line tolerance, in standard deviations of the scatter. (a number > 0)
      tolerance_min: 0.1  # Smallest measured line tolerance (m). (a number > 0)
      gap_spacings: 5.0  # A gap of more than this many in-row spacings inside a line is bridged only when the neighbouring lines have plants beside it; a gap they share is an alley that ends the lines. (a number > 0)
      line_gap: 5.0  # Largest gap bridged inside a planting line without neighbouring lines to compare with. (a number > 0)
      line_gap_max: 30.0  # Largest gap ever bridged inside one planting line (a wider gap is a headland). (a number > 0)
      min_line_plants: 4  # Fewest plants of a planting line. (an integer >= 2)
      coral_lambda: 0.4  # CORAL smoothness weight lambda (Eq. 1), in units of the line tolerance. (a number >= 0)
      coral_beta: 3.3  # CORAL label cost beta (Eq. 1), in units of the line tolerance (about the plants a line must explain to pay for itself). (a number >= 0)
      coral_neighbours: 6  # k of the k-nearest-neighbour graph of the smoothness term. (an integer >= 1)
      min_row_overlap: 0.3  # Overlap of the two lines of a row, as a fraction of the shorter one. (a number >= 0 and <= 1)
      section_spacing_change: 0.25  # Relative change of row width that starts a new section. (a number > 0)
      section_plant_spacing_change: 0.5  # Relative change of plant spacing along the lines that starts a new section. (a number > 0)
      bent_blocks: true  # Measure the bow the planting lines of a block share (rows planted side by side bend together) and fit the lines with it taken out (reasoning/bow.py).
      seed: 0  # Seed of the random choices of the line search (repeatable runs). (an integer >= 0)
    reason_every: 1  # keyframes between two runs of the scene-level reasoning (an integer >= 1)
/**/bag_player:
  ros__parameters:
    bag: ''  # path of the bag: directory, .db3, .mcap or ROS 1 .bag
    rate: 1.0  # playback speed factor; 0 = as fast as possible (a number >= 0)
    start_offset: 0.0  # s; skip the first seconds of the bag (a number >= 0)
    duration: 0.0  # s; play only this long (0 = to the end) (a number >= 0)
    loop: false  # restart at the end (never signals done)
    remap: []  # "from:=to" topic renames (from = as recorded)
    publish_clock: false  # publish /clock with the bag time (for use_sim_time)
    lockstep: false  # wait for the pipeline's acknowledgement of each trigger message
    lockstep_topic: osiris/odometry  # acknowledgement topic
    lockstep_type: nav_msgs/msg/Odometry  # its type (first field must be std_msgs/Header)
    lockstep_trigger_topic: ''  # trigger topic as recorded; '' = first image topic by name
    lockstep_timeout: 30.0  # s; release an unacknowledged trigger after this long (a number >= 0)
    lockstep_keyframe_topic: osiris/keyframe/pose  # keyframes (header-stamped): their trigger also waits for the pipeline
    lockstep_pipeline_topic: osiris/scene_graph/updated  # std_msgs/Header with the stamp of each keyframe the whole pipeline has finished ('' = acknowledge keyframes like other frames)
    reliable: true  # RELIABLE QoS on sensor topics (lock-step needs it); else BEST_EFFORT
    queue_depth: 10  # publisher history depth (an integer >= 1)
    wait_for_subscribers: 0.0  # s; before playing, wait up to this long until every topic of wait_topics has a subscriber (and, in lock-step, lockstep_topic a publisher) (a number >= 0)
    wait_topics: []  # topics (as published) to wait for; [] = the bag's camera topics, else all played; + /clock
    wait_for_nodes: []  # with wait_for_subscribers > 0: also wait until these nodes announced themselves ready on osiris/ready (stage loaded, inputs connected); [''] = none
    exit_on_end: true  # exit after the done signal
    done_topic: bag_player/done  # output, latched: std_msgs/Empty at the end of the bag
