"""The set around the objects: what lights them and what they stand on and in front of.

`environments` is the HDR pool (bpy's studio lights, procedural HDRs, user folders) and its portable
references; `surfaces` the material library drawn for the table and the room (procedural families,
user PBR sets found by `pbr`'s file naming); `room` the room of floor and walls around a table on
legs, and the area / spot lights; `markers` the ArUco pose plate and the pose from its markers.

Above `view` (markers project through the camera model) and `description`; never imports `objects`
or `layout`.
"""
