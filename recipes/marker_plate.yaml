# Marker plate in air: the pose plate of recipes/underwater_markers.yaml on a table, seen by a
# perspective camera with mild OpenCV distortion. Camera poses can be checked by detecting the
# markers and solving PnP against meta.json's `markers` corners (docs/poses-and-lenses.md).
#   opacify run recipes/marker_plate.yaml --out data/marker_plate
# Every field is documented in docs/recipe-reference.md; omitted fields keep their defaults.

name: marker_plate
seed: 5
samples: 200
views_per_scene: 4
samples_per_shard: 50
outputs: [transparent, opaque, mask_obj, mask_tr, depth, normal, per_object, augmented]

render:
  width: 640
  height: 480
  samples: 64
  denoise: true
  filter_width: 1.0            # a sharper pixel filter than Blender's 1.5 px: crisper marker corners

camera:
  focal_mm: [24, 35]
  distortion: {model: opencv, coeffs: [-0.12, 0.03, 0.0005, -0.0005, 0.0]}   # k1, k2, p1, p2, k3
  distance: [0.4, 1.5]
  elevation_deg: [30, 85]
  look_at_jitter: 0.02
  framing:
    fill: [0.75, 1.0]          # the plate fills most of the image height: markers of 40+ px
    min_markers: 12            # of the 16, whole in the image
  exposure:
    ev_offset: [-0.3, 0.3]

markers:
  enabled: true
  dictionary: DICT_5X5_100
  rows: 5
  cols: 5
  layout: border
  size_m: 0.06
  spacing_m: 0.01
  margin_m: 0.015

transparent:
  count: [3, 3]
  height: [0.06, 0.14]
distractors:
  count: [2, 2]
  size: [0.03, 0.08]

augment:
  inpainter: telea
