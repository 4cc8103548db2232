# VO stress profile (issue 10): a car-like wide-baseline camera (KITTI-like: 1241x376, 82 deg
# horizontal FOV, 0.54 m baseline, 1.65 m high, level) at 10 Hz driving 12 m/s (1.2 m per frame)
# along 70 m vine rows with 10 m lanes and a sharp 5 m-radius U-turn at 3 m/s (~3.4 deg per frame).
# Short on purpose: render 20 s (200 frames) with scripts/make_farm_bag.py under nice.
name: vo_car
seed: 31
crops:
  grape:
    spacing: [1.3, 1.7]
    missing: 0.05
    height: [1.6, 1.9]
    width: [1.5, 1.9]
    depth: [0.45, 0.6]
    canopy_base: 0.75
    lobes: [6, 9]
    trunk_radius: 0.035
    leaf_color: [0.16, 0.30, 0.06]
    fruit: {count: [6, 10], radius: [0.009, 0.012], color: [0.20, 0.06, 0.16], zone: [0.4, 0.62],
            bunch: 14, bunch_length: 0.16}
    soil_strip: 0.8
    post_height: 1.9
    post_every: 6.0
sections:
  - {crop: grape, lines: 4, line_length: 70.0, lane_spacing: 10.0}
headland_width: 16.0
curvature_amplitude: 0.5
curvature_wavelength: 90.0
ground:
  slope: [0.01, 0.0]
  undulation: 0.05
  undulation_wavelength: 15.0
  path_width: 2.0
sun: {azimuth_deg: 70.0, elevation_deg: 40.0, ambient: 0.35, strength: 0.9}
trajectory:
  lanes: [[0, 0], [0, 1]]
  speed: 12.0
  turn_speed: 3.0
  accel: 3.0
  start_before: 5.0
  turn_overshoot: 2.0
  camera_height: 1.65
  camera_pitch_deg: 0.0
  vibration_deg: 0.2
  vibration_z: 0.005
  lateral_wander: 0.1
  path_smoothing: 1.0
camera:
  resolution: 1241x376
  hfov_deg: 81.7
  baseline: 0.54
  fps: 10.0
  duration: 20.0
  exposure_variation: 0.2
  motion_blur: 0.004
