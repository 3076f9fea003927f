# Quickstart: a handful of paired transparent / opaque-metallic samples at a modest size.
# opacify run recipes/quickstart.yaml --out data/quickstart
name: quickstart
seed: 0
samples: 8
samples_per_shard: 4
render:
  width: 320
  height: 240
  samples: 32
  denoise: true
camera:
  distance: [0.3, 2.5]         # framing picks the distance in this range
  framing:
    fill: [0.7, 1.0]           # the objects' bounding sphere spans 70-100 % of the image height
    min_visible: 0.95          # redraw views that cut off the glass
  exposure:
    ev_offset: [-0.5, 0.5]     # auto-exposure plus a seeded compensation (docs/camera.md)
transparent:
  count: [1, 3]
distractors:
  count: [0, 2]
