"""The trainer side: streaming loaders over the shards, editing-model triplets and mask noise."""
