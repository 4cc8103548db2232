# Held-out appearance for the segmentation figures (issue 8): no training image of the learned
# segmenter came from this style. It differs from the training farms (perception/segmentation/
# training_data.py) and from the demo in: blue-green foliage (blue channel 0.17, outside the training
# range 0.02-0.12), wide hedge-like currant bushes of 12-16 smooth-but-rough lobes (training 3-13,
# roughness 0.45 vs 0.10-0.35), bright red fruit, a low evening sun from the west (9 degrees, below the
# training range 12-75: long shadows across the lanes) with dim ambient light, wide 1.4 m tracks, and,
# in the evaluation, texture shapes outside the training ranges (training_data.HELD_OUT_TEXTURES:
# long narrow leaves, coarse gravel, long grass).
name: unseen_style
seed: 4242
crops:
  currant:
    spacing: [1.0, 1.3]
    missing: 0.03
    height: [1.2, 1.6]
    width: [1.1, 1.4]
    depth: [0.9, 1.2]
    min_gap: -0.05
    lobes: [12, 16]
    roughness: 0.45
    leaf_clusters: [40, 60]
    leaf_cluster_radius: [0.06, 0.1]
    leaf_color: [0.07, 0.21, 0.17]
    fruit: {count: [20, 30], radius: [0.007, 0.01], color: [0.55, 0.04, 0.04], zone: [0.3, 0.8],
            bunch: 6, bunch_length: 0.06}
    soil_strip: 1.4
    post_every: 5.0
    post_height: 1.5
    post_radius: 0.04
sections:
  - {crop: currant, lines: 5, line_length: 20.0, lane_spacing: 3.6}
headland_width: 6.0
curvature_amplitude: 0.2
ground:
  slope: [0.015, 0.0]
  undulation: 0.06
  path_width: 1.4
sun: {azimuth_deg: 265.0, elevation_deg: 9.0, ambient: 0.22, strength: 1.1}
trajectory:
  lanes: [[0, 1], [0, 2]]
  speed: 1.0
camera:
  resolution: vga
  duration: 30.0
