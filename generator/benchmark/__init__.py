"""Sim-to-real benchmarks: reference networks trained on Opacify data, scored on real frames.

depth_completion  the `opacify benchmark depth-completion` driver: train or load, score, compare
training          the training loop, held-out selection, prediction
model, augment    the networks and the sensor-dropout / camera-look augmentation
checkpoint        model.pt files (and the shipped one, models/)
scoring, figures  the metrics next to the baselines; the report's tables and error maps
synthetic, real, frames   the Opacify, ClearGrasp and TransCG readers and the shared camera
complete          `opacify complete`: the network on a folder of real frames
"""
