# underwater_markers' render settings before its render.quality was tuned (bench_quality.py
# --baseline): 64 samples for both images of the pair, Blender's adaptive sampling defaults.
# `quality: {}` is the defaults.
render:
  samples: 64
  denoise: true
  quality: {}
