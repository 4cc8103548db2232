# VO stress profile (issue 10): a farm run (ZED 2i, VGA, 15 Hz) along a 10 m blueberry row, a tight
# 1.5 m-radius U-turn on the grass of a wide headland (the track is 5 m further out), and back,
# with auto-exposure changes (0.5 stop rms, ~3 s) and motion blur (20 ms exposure).
# 24 s = 360 frames: render with scripts/make_farm_bag.py under nice.
name: vo_uturn
seed: 19
crops:
  blueberry:
    spacing: [0.7, 1.2]
    missing: 0.06
    height: [1.0, 1.5]
    width: [0.7, 1.1]
    depth: [0.6, 0.9]
    lobes: [5, 9]
    leaf_color: [0.10, 0.24, 0.05]
    fruit: {count: [10, 18], radius: [0.008, 0.011], color: [0.10, 0.11, 0.30], zone: [0.25, 0.95],
            bunch: 5, bunch_length: 0.05}
    soil_strip: 1.0
    post_every: 0.0
sections:
  - {crop: blueberry, lines: 3, line_length: 10.0, lane_spacing: 3.0}
headland_width: 10.0
treeline_distance: 14.0
ground:
  slope: [0.01, -0.006]
  undulation: 0.04
  undulation_wavelength: 12.0
sun: {azimuth_deg: 200.0, elevation_deg: 35.0, ambient: 0.35, strength: 0.9}
trajectory:
  lanes: [[0, 0], [0, 1]]
  speed: 1.0
  turn_speed: 0.7
  turn_overshoot: 0.5
  path_smoothing: 0.25
  camera_height: 0.7
  camera_pitch_deg: 10.0
camera:
  resolution: vga
  fps: 15.0
  duration: 24.0
  exposure_variation: 0.5
  exposure_period: 3.0
  motion_blur: 0.02
