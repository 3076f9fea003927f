# Underwater marker plate (Klein et al., "Monocular Underwater Vision Pipeline for 6DoF Annotations",
# sections 2.1-2.4): five objects on an ArUco pose plate at the
# bottom of a pool or a lake, seen by a fisheye camera in a flat-port housing from 0.5-5.5 m on the
# upper hemisphere. Per-object depth passes (seed Eq. 1-3) and the inpainting augmentation
# (augmented.png: the plate removed, the objects kept) come with every sample; `opacify export
# DIR --format bop OUT` writes the 6D pose labels.
#   opacify validate recipes/underwater_markers.yaml
#   opacify run recipes/underwater_markers.yaml --out data/underwater --workers 2
# Every field is documented in docs/recipe-reference.md; omitted fields keep their defaults.

name: underwater_markers
seed: 4
samples: 1000
views_per_scene: 4           # the plate stays, the camera moves (as a diver does)
samples_per_shard: 50
outputs: [transparent, opaque, mask_obj, mask_tr, depth, normal, per_object, augmented]

render:
  width: 640
  height: 480
  samples: 256                 # the water scatters: at 64 the glass was 26-33 dB against a reference
  denoise: true                # the RGB images only; labels and markers' geometry are exact
  quality:                     # (bench/bench_quality.py, docs/scaling.md)
    noise_threshold: 0.002     # Cycles reads noise before exposure: dark, murky water stopped at ~100
    opaque_samples: 64         # the metal twin keeps the 64 it always had
  max_bounces: 12
  transmission_bounces: 12

camera:
  # 36 mm sensor width, 17 mm equidistant fisheye: ~119 degrees across in air, ~81 degrees in the
  # water behind the flat port (the port's refraction narrows the view, n = 1.333)
  focal_mm: 17
  distortion: {model: fisheye, coeffs: [0.02, -0.01, 0.0, 0.0]}   # OpenCV's k1..k4 (equidistant)
  distance: [0.5, 5.5]         # metres from the plate's objects
  elevation_deg: [15, 89]      # the upper hemisphere
  azimuth_deg: [0, 360]
  look_at_jitter: 0.05
  framing:
    min_markers: 8             # of the 16, whole in the image (redraws the view otherwise)
  exposure:                    # metering on the brightest channel keeps the cyan cast unclipped
    ev_offset: [-0.3, 0.3]

markers:
  enabled: true
  dictionary: DICT_5X5_100
  rows: 5
  cols: 5
  layout: border               # 16 markers on the plate's outer ring, the objects inside it
  size_m: 0.16                 # large markers: still detectable from 5 m through turbid water
  spacing_m: 0.02
  margin_m: 0.03
  thickness_m: 0.02
  pixels_per_bit: 12

transparent:                   # three transparent targets ...
  count: [3, 3]
  height: [0.12, 0.3]
  wall_thickness: [0.003, 0.008]
distractors:                   # ... and two opaque, featureless ones (the paper's barrels, pyramids)
  count: [2, 2]
  size: [0.08, 0.25]
  shapes: [box, cylinder, cone, sphere, torus]

table:                         # the pool floor / lake bed
  size: [8, 12]
  textures: [tiles, noise, plain]
  roughness: [0.5, 0.95]

environment:
  strength: [2.0, 4.0]         # daylight from above the surface; the water absorbs most of it

underwater:
  enabled: true
  ior: 1.333
  housing: flat_port           # camera in air behind a flat port: focal length x ~1.33 in the water
  depth_above_camera_m: [0.3, 2.0]
  waters:                      # coefficients per linear-RGB channel, 1/m
    pool:                      # clear, chlorinated: pure water's absorption (red first), little scattering
      weight: 1
      absorption: [0.35, 0.06, 0.03]
      scattering: [0.02, 0.02, 0.025]
      turbidity: [0.5, 3.0]    # multiplies the scattering, sampled per scene
      anisotropy: 0.85
    lake:                      # fresh-water lake: dissolved organics absorb blue, silt scatters
      weight: 1
      absorption: [0.45, 0.15, 0.3]
      scattering: [0.15, 0.18, 0.16]
      turbidity: [0.5, 2.0]
      anisotropy: 0.85
  caustics:
    probability: 0.6           # sunlit scenes: a web of caustic light on the floor
    power_w: [300, 1000]
    cell_m: [0.1, 0.35]
    sharpness: [8, 16]

augment:
  inpainter: telea             # or ns, or "my_package.module:function" (e.g. a diffusion inpainter)
  radius_px: 5
