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
transparent:
  count: [1, 3]
distractors:
  count: [0, 2]
