# TransCG-like tabletop for depth-completion training (TCG-Depth, Symmetry 2026): transparent and opaque objects,
# RGB + simulated raw sensor depth (RealSense D435-like: holes and behind-glass depth on glass,
# depth-dependent noise, edge dropout) + ground-truth depth.
# opacify run recipes/depth_completion.yaml --out data/depth_completion
# opacify export data/depth_completion --format transcg data/transcg_layout
name: depth_completion
seed: 1
samples: 2000
views_per_scene: 4             # several views of one settled scene, like TransCG's perspectives
samples_per_shard: 100
outputs: [transparent, opaque, mask_obj, mask_tr, depth, normal, depth_raw]
render:
  width: 640                   # D435 aspect (TransCG is 1280x720; trainers resize)
  height: 360
  samples: 64
  denoise: true
camera:
  focal_mm: 28                 # fixed: TransCG stores one K per camera
  sensor_width_mm: 36
  distance: [0.45, 0.9]        # TransCG's working range is 0.3-1.5 m
  elevation_deg: [35, 75]
  exposure:
    ev_offset: [-0.5, 0.5]
  sensor:                      # a D435's colour camera: a little noise and white-balance error
    white_balance_error: 0.05
    noise: {enabled: true, full_well_e: [4000, 8000], read_noise_e: [2, 4]}
transparent:
  count: [2, 5]
  decorations: {cap: 0.3, label: 0.2, base: 0.1, block: 0.1}
distractors:
  count: [1, 4]
sensor_depth:
  model: rule
  profile: realsense_d435
  transparent:
    missing: 0.6               # glass mostly returns nothing ...
    behind: 0.4                # ... or a depth a few cm behind its surface (far side / what is behind, mixed)
