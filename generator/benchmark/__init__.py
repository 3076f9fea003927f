"""Sim-to-real benchmark: a reference depth-completion network trained on Opacify data, scored on real frames."""
