# Second-crop variant: a vineyard (vines on trunks trained into a hedge along trellis wires, posts
# every 6 m, lanes 2.5 m, rows 40 m) with stronger curvature and slope, for checking that
# parameters generalise beyond the berry farm. The drive covers rows 2, 3 and 4.
name: vineyard
seed: 23
crops:
  grape:
    spacing: [1.1, 1.5]
    missing: 0.04
    height: [1.6, 1.9]
    width: [1.4, 1.8]
    depth: [0.4, 0.55]
    canopy_base: 0.8
    lobes: [6, 9]
    trunk_radius: 0.035
    leaf_color: [0.17, 0.30, 0.06]
    fruit: {count: [6, 10], radius: [0.009, 0.012], color: [0.22, 0.28, 0.06], zone: [0.42, 0.6],
            bunch: 14, bunch_length: 0.16}
    soil_strip: 0.7
    post_height: 1.9
    post_every: 6.0
sections:
  - {crop: grape, lines: 7, line_length: 40.0, lane_spacing: 2.5}
headland_width: 6.0
curvature_amplitude: 1.0
curvature_wavelength: 90.0
ground:
  slope: [0.02, 0.01]
  undulation: 0.05
  undulation_wavelength: 15.0
  path_width: 0.8
sun: {azimuth_deg: 60.0, elevation_deg: 35.0, ambient: 0.35, strength: 0.9}
trajectory:
  lanes: [[0, 2], [0, 3], [0, 4]]
  speed: 0.9
  turn_speed: 0.5
camera:
  resolution: vga
  duration: 40.0
