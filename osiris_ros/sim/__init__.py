"""Synthetic ZED 2i runs through procedural row-crop farms, with full ground truth.

Modules: profile (farm profile dataclasses, config/farms/*.yaml), layout (lines, plants, posts,
ground surface), plants (meshes), farm (generation, ground raster, farm model save/load),
ground_truth (the ground_truth.json document), trajectory (the robot's drive),
textures (world-anchored mip-mapped procedural textures), camera (ZED 2i model), renderer
(open3d RaycastingScene stereo + ground-truth depth/semantics), bag_writer (rosbag2 via rosbags),
dataset (OUT/{bag, ground_truth.json, farm, manifest.json}, generated on demand).

Stable API for other stages:
    osiris_ros.sim.farm.load_farm(dir) -> Farm
    osiris_ros.sim.renderer.render_ground_truth(farm, T_odom_cam_optical, camera) -> (depth, labels)
    osiris_ros.sim.dataset.make_farm_bag(profile_yaml, out, ...) -> FarmRun(root, bag, ground_truth, farm_dir)
"""
