# Demo farm: a blueberry section (bushes, lanes 3 m) and a grape section (vines on trunks with
# trellis posts, lanes 2.8 m), rows 18 m long, a 6 m road between the sections, windbreak trees.
# The drive goes up and down berry rows 1-3, crosses to the grape rows 0-1, with U-turns in the
# headland; the default 30 s (450 stereo frames at 15 Hz) covers berry row 1, a U-turn and part
# of row 2; --duration 140 drives the whole plan through both sections.
name: demo
seed: 7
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
  - {crop: blueberry, lines: 5, line_length: 18.0, lane_spacing: 3.0}
  - {crop: grape, lines: 4, line_length: 18.0, lane_spacing: 2.8}
headland_width: 7.0
section_gap: 6.0
curvature_amplitude: 0.3
curvature_wavelength: 70.0
ground:
  slope: [0.01, -0.006]
  undulation: 0.04
  undulation_wavelength: 12.0
sun: {azimuth_deg: 140.0, elevation_deg: 42.0, ambient: 0.35, strength: 0.9}
trajectory:
  lanes: [[0, 1], [0, 2], [0, 3], [1, 0], [1, 1]]
  speed: 1.0
  turn_speed: 0.6
  camera_height: 0.7
  camera_pitch_deg: 10.0
camera:
  resolution: vga
  fps: 15.0
  duration: 30.0
