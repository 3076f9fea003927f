# Liquids: glass and plastic vessels holding water, juice, wine, milk and oil, and pills, beans, pebbles
# or a spoon (docs/liquids.md), on a library table in a room, with mask_content: the contents seen
# through their vessel, each linked to it.
#   opacify validate recipes/liquids.yaml
#   opacify run recipes/liquids.yaml --out data/liquids --workers 4
# Every field is documented in docs/recipe-reference.md; omitted fields keep their defaults.

name: liquids
seed: 0
samples: 1000
views_per_scene: 4
samples_per_shard: 100
split: train
outputs: [transparent, opaque, mask_obj, mask_tr, depth, normal, mask_content, depth_content, depth_empty]

render:
  width: 512
  height: 512
  samples: 128
  denoise: true
  max_bounces: 16
  transmission_bounces: 24   # glass, liquid, glass: twice the interfaces of an empty vessel

camera:
  focal_mm: [30, 50]
  distance: [0.4, 1.0]
  elevation_deg: [10, 55]    # liquids are seen from the side, through the glass
  azimuth_deg: [0, 360]
  look_at_jitter: 0.02
  exposure:
    mode: auto
    ev_offset: [-0.5, 0.5]

transparent:
  count: [2, 4]
  kinds: [bottle, cup, wine_glass, beaker, flask, vase, jar]   # no bowls: shallow, mostly spilled when tilted
  height: [0.08, 0.22]
  wall_thickness: [0.002, 0.005]
  decorations:
    cap: 0.4
    label: 0.2
  lying_probability: 0.0     # an open vessel on its side holds nothing

# Each vessel holds liquid with this probability, filled to a share of its inner volume; the surface
# stays horizontal (a tilted vessel keeps what stays under its rim's lowest point).
liquids:
  probability: 0.8
  fill: [0.15, 0.9]
  bubbles: [0, 30]           # air bubbles per liquid, most clinging to the glass
  # types: the defaults water (x2), juice, wine, milk, oil; override e.g.
  # types: {water: {weight: 1, ior: 1.333, absorption_density: [0, 2]}}

# Pills, beans, pebbles or a spoon dropped into a vessel (one kind each), the liquid filled around them.
contents:
  probability: 0.35
  # kinds: the defaults pill, bean, pebble, spoon (weight 0.5); a kind listed keeps its other defaults, e.g.
  # kinds: {bean: {count: [10, 40]}, spoon: {weight: 1}}

distractors:
  count: [1, 3]
  size: [0.03, 0.10]
  shapes: [box, cylinder, sphere, cone, torus]

table:
  size: [0.9, 1.4]
  surface: library
room:
  enabled: true
  size: [3.0, 6.0]           # at least 2 x (camera distance 1.0 m + 0.3 m)
lights:
  count: [0, 2]
