"""Where the objects come to rest (recipe `placement`): poses on the table and how they were found.

`placement` is placement.mode rest: stable rest poses and non-overlapping footprints on the table
plane; `clutter` is placement.mode drop / pile: containers, drop spots, the settle and the contact
check of the settled meshes; `physics` the PyBullet world both the drop and the vessels' solid
contents settle in.

Above `description` only: no objects, set or camera here (meshes and supports come in as arguments).
"""
