# Quickstart: a handful of paired transparent / opaque-metallic samples at a modest size.
# opacify run recipes/quickstart.yaml --out data/quickstart
name: quickstart
seed: 0
samples: 8
samples_per_shard: 4
render:
  width: 320
  height: 240
  samples: 32                  # the most a pixel takes
  denoise: true
  quality:                     # bench/bench_quality.py (docs/scaling.md): the glass PSNR of Blender's
    noise_threshold: 0.05      # default (0.01, automatic minimum) at 1.16x the samples per hour; pixels
    min_samples: 8             # stop after 8 samples once under the threshold (24 of 32 on average)
    opaque_samples: 12         # the metal twin converges sooner: 42.7 dB on its objects at 12 (45.5 at 32)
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
