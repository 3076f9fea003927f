"""The dataset, in a local folder or behind an fsspec URL: one module per job, no renderer.

layout     where everything lives in a dataset folder; the atomic JSON write
members    the member catalog: which files each output gives a sample
plan       the deterministic shard plan (indices and keys per shard)
encode     a sample's members from the raw passes (PNG, EXR, meta.json)
staging    crash-safe staging of finished samples; crash accounting of the ones in flight
shards     writing, reading and scanning shard tars; per-sample digests
manifest   manifest.json and the resume state (.opacify/recipe.json)
target     `Target`: the dataset's folder or URL, through which every operation reads and writes
verify     `opacify verify`: every shard re-checked against the manifest
rebuild    `opacify verify --rebuild-manifest`: records and manifest from the tars alone
reader     `read_samples`: streaming the samples, refusing damaged or hostile ones
integrity  the checks that keep damaged or hostile data out (keys, decoding, output paths)
lock       one writer per dataset folder
"""
