"""The dataset on disk or behind an fsspec URL: members, shard plan, staging, shard tars,
manifest, verification, the writer lock and the checks that keep damaged data out. No renderer.
"""
