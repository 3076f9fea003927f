# Sim-to-real depth completion: what the benchmark's reference checkpoint trains on (docs/benchmark.md).
# Glass and plastic dropped among opaque clutter on library tables in rooms (walls and windows behind),
# lamps, the colour-camera model and the D435 raw-depth model fitted to real captures of glass.
# Camera distance, elevation and glass coverage follow real RGB-D captures of glass on tables
# (ClearGrasp real: 0.48-0.86 m to the objects, glass ~6 % of the image).
#   opacify run recipes/sim2real.yaml --out data/sim2real --workers 2
#   opacify benchmark depth-completion --train data/sim2real --real REAL --out runs/sim2real
name: sim2real
seed: 34
samples: 480
views_per_scene: 4             # the physics settle is paid once per scene
samples_per_shard: 80
split: train
outputs: [transparent, mask_obj, mask_tr, depth, normal, depth_raw]
render:
  width: 320                   # the benchmark model's size (the D435's 16:9)
  height: 180
  samples: 16
  denoise: true
  max_bounces: 12
  transmission_bounces: 12
camera:
  focal_mm: 28                 # one K for the run: a CNN has no idea of intrinsics
  sensor_width_mm: 36
  distance: [0.45, 0.9]
  elevation_deg: [30, 70]
  azimuth_deg: [0, 360]
  look_at_jitter: 0.08         # the glass is not always in the middle
  exposure:
    mode: auto
    ev_offset: [-0.7, 0.5]
  sensor:                      # a D435's colour camera: noise and white-balance error
    white_balance_error: 0.08
    noise: {enabled: true, full_well_e: [3000, 8000], read_noise_e: [2, 5]}
transparent:
  count: [1, 4]
  kinds: [bottle, cup, wine_glass, beaker, flask, bowl, vase, jar]
  height: [0.06, 0.2]
  decorations: {cap: 0.3, label: 0.2, base: 0.1, block: 0.1}
  lying_probability: 0.3       # real captures have bottles and cups on their sides
distractors:
  count: [2, 6]
  size: [0.04, 0.16]
  shapes: [box, cylinder, sphere, cone, torus]
  metallic_probability: 0.15
placement:
  mode: drop
  spread: 1.0
  friction: [0.4, 0.8]
  restitution: [0.0, 0.2]
  max_seconds: 3.0
  container:
    probability: 0.1
    kinds: [tray, bin, box]
table:
  size: [0.9, 1.6]
  surface: library
surfaces:
  families: [wood, marble, tiles, fabric, concrete, plaster, brushed_metal, laminate, cardboard, brick, terrazzo, granite]
room:
  enabled: true
  size: [3.5, 6.0]
  wall_height: [2.5, 3.0]
  table_height: [0.72, 0.95]
  window_probability: 0.6
  shelf_probability: 0.5
lights:
  count: [0, 2]
  kinds: [area, spot]
  power_w: [40, 300]
  distance: [1.0, 2.0]
  elevation_deg: [35, 80]
environment:
  blender_weight: 1.0
  procedural_weight: 1.0
  strength: [0.7, 1.5]
  rotation_deg: [0, 360]
sensor_depth:
  model: rule
  profile: realsense_d435
  transparent:
    missing: 0.5               # real D435 glass: 45 % holes, 40 % behind-glass returns
    behind: 0.5
