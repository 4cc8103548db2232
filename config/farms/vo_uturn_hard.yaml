# VO stress profile (issue 10), harder variant of vo_uturn: a 4 m row, then a tight 1.5 m-radius
# U-turn at 0.9 m/s (2.3 deg per frame) on the grass of a wide headland, the camera pitched 18 deg
# down (mostly grass in view), no near windbreak, 0.8 stop exposure swings, 40 ms motion blur and
# double sensor noise. 14 s = 210 frames: render with scripts/make_farm_bag.py under nice.
name: vo_uturn_hard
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
  - {crop: blueberry, lines: 3, line_length: 4.0, lane_spacing: 3.0}
headland_width: 10.0
treeline_distance: 40.0
ground:
  slope: [0.01, -0.006]
  undulation: 0.04
  undulation_wavelength: 12.0
sun: {azimuth_deg: 200.0, elevation_deg: 35.0, ambient: 0.35, strength: 0.9}
trajectory:
  lanes: [[0, 0], [0, 1]]
  speed: 1.0
  turn_speed: 0.9
  turn_overshoot: 0.5
  path_smoothing: 0.25
  camera_height: 0.7
  camera_pitch_deg: 18.0
camera:
  resolution: vga
  fps: 15.0
  duration: 14.0
  noise: 3.0
  exposure_variation: 0.8
  exposure_period: 3.0
  motion_blur: 0.04
