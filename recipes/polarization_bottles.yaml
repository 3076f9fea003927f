# "Depth Estimation for Picking Transparent Objects Using a Polarization Camera": 3-5 randomly placed transparent and opaque
# plastic bottles on a table under a random HDR, rendered by Cycles (the pair, labels) and by
# Mitsuba 3 (Stokes S0..S3, I0/I45/I90/I135, DoLP, AoLP) from the same scene description.
# opacify run recipes/polarization_bottles.yaml --out data/polarization
name: polarization_bottles
seed: 2
samples: 500
samples_per_shard: 100
outputs: [transparent, opaque, mask_obj, mask_tr, depth, normal, stokes, plane_distance]
render:
  width: 512
  height: 512
  samples: 64
  denoise: true
camera:
  focal_mm: [30, 40]
  distance: [0.6, 1.0]
  elevation_deg: [30, 70]
  exposure:
    ev_offset: [-0.5, 0.5]
transparent:
  count: [2, 3]                # transparent PET bottles ...
  kinds: [bottle]
  height: [0.15, 0.30]
  wall_thickness: [0.0003, 0.0008]   # PET bottle walls are thin
  decorations: {cap: 0.8, label: 0.5}
  lying_probability: 0.3
  classes:
    pet:
      ior: [1.57, 1.59]       # polyethylene terephthalate
      roughness: [0.0, 0.05]
      tint_saturation: [0.0, 0.15]
distractors:
  count: [1, 2]                # ... plus opaque plastic bottles: 3-5 bottles in all
  shapes: [bottle]
  size: [0.15, 0.30]
  metallic_probability: 0.0
  roughness: [0.1, 0.4]
polarization:
  spectral: false              # a monochrome polarization camera (Sony IMX250MZR-like)
  samples: 128
  max_depth: 16
  mosaic: true
