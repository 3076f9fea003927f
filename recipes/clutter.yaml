# Clutter: piles of glass, plastic and opaque objects, stacked on each other and heaped in trays,
# bins and cardboard boxes (physics placement, docs/scenes.md), the paired transparent / opaque
# images plus masks, depth and normals.
#   opacify validate recipes/clutter.yaml
#   opacify run recipes/clutter.yaml --out data/clutter --workers 4
# Every field is documented in docs/recipe-reference.md; omitted fields keep their defaults.

name: clutter
seed: 0
samples: 1000
views_per_scene: 5       # the pile is settled once per scene (a few seconds), then seen from 5 cameras
samples_per_shard: 100
split: train

render:
  width: 512
  height: 512
  samples: 256                # glass behind glass converges slowly: glass PSNR against a 1024-spp
  denoise: true                # reference 29.3-32.2 dB at 128, +1.0-1.8 dB at 256 (docs/scaling.md)
  max_bounces: 16
  transmission_bounces: 16   # piles stack glass behind glass

camera:
  focal_mm: [30, 50]
  distance: [0.3, 1.5]
  elevation_deg: [30, 80]    # piles and bins are seen from above, as a robot's camera does
  azimuth_deg: [0, 360]
  look_at_jitter: 0.02
  framing:
    fill: [0.6, 0.95]        # the pile's bounding sphere spans 60-95 % of the image height
    min_visible: 0.8
  exposure:
    mode: auto
    ev_offset: [-0.5, 0.5]

transparent:
  count: [3, 6]
  kinds: [bottle, cup, wine_glass, beaker, flask, bowl, vase, jar]
  height: [0.06, 0.2]
  wall_thickness: [0.002, 0.005]
  decorations:
    cap: 0.4
    label: 0.3

distractors:
  count: [2, 4]
  size: [0.03, 0.10]
  shapes: [box, cylinder, sphere, cone, torus]
  metallic_probability: 0.2

# Objects are dropped one by one onto the ones before (a pile); half the scenes pile them into a
# container. Objects that end up resting on nothing real are left out and listed in meta.json.
placement:
  mode: pile
  friction: [0.5, 0.9]
  restitution: [0.0, 0.1]
  max_seconds: 3.0         # per dropped object
  container:
    probability: 0.5
    kinds: [tray, bin, box]

environment:
  blender_weight: 1.0
  procedural_weight: 1.0
  strength: [0.7, 1.5]
  rotation_deg: [0, 360]

# The bins stand on a table in a room; table, floor and walls from the material library.
table:
  size: [0.9, 1.4]
  surface: library
room:
  enabled: true
  size: [4.0, 6.0]           # at least 2 x (camera distance 1.5 m + 0.3 m)
lights:
  count: [0, 2]
