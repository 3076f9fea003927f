# quickstart's render settings before its render.quality was tuned (bench_quality.py --baseline):
# Blender's adaptive sampling (threshold 0.01, automatic minimum) and its automatic-size importance
# map of the HDR.
render:
  samples: 32
  denoise: true
  quality:
    noise_threshold: 0.01
    min_samples: 0
    environment_map: null
