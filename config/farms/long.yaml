# The paper's berry farm at full scale: 14 rows (15 planting lines) of 250 m, lanes 3 m apart,
# bushes 0.7-1.2 m apart. For scale tests of the farm model and ground truth (a whole bag of it
# would be ~15 min of drive); the drive covers three rows like the paper's run (two adjacent rows
# and one after a one-row gap).
name: long
seed: 11
crops:
  blueberry:
    spacing: [0.7, 1.2]
    missing: 0.06
    height: [1.0, 1.5]
    width: [0.7, 1.1]
    depth: [0.6, 0.9]
    lobes: [5, 9]
    lobe_subdivisions: 1
    leaf_clusters: [0, 0]  # scale test: keep the mesh light (~1k faces per bush)
    leaf_color: [0.10, 0.24, 0.05]
    fruit: {count: [10, 18], radius: [0.008, 0.011], color: [0.10, 0.11, 0.30], zone: [0.25, 0.95],
            bunch: 5, bunch_length: 0.05}
    soil_strip: 1.0
    post_every: 25.0
sections:
  - {crop: blueberry, lines: 15, line_length: 250.0, lane_spacing: 3.0}
headland_width: 8.0
curvature_amplitude: 0.8
curvature_wavelength: 200.0
ground:
  slope: [0.004, 0.01]
  undulation: 0.06
  undulation_wavelength: 20.0
  raster_resolution: 0.05
trajectory:
  lanes: [[0, 4], [0, 5], [0, 7]]
camera:
  resolution: hd720
  duration: 60.0
