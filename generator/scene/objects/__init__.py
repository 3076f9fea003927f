"""What is placed on the table and labelled: the objects of a scene and what fills them.

`vessels` builds the procedural vessel library (thick-walled surfaces of revolution, their cavity
for liquids); `meshes` is the content-named PLY I/O every renderer reads and the loader of user
meshes; `contents` drops solid contents (pills, beans, pebbles, a spoon) into settled vessels;
`liquids` fills a vessel's cavity to a level surface; `packing` packs spheres into a closed mesh
(the contents' starting spots, a liquid's bubbles).

Above `layout` (contents settle with its physics) and `description`; never imports `set` or `view`.
"""
