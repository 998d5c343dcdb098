"""Experiment runners built on the training core: the side-by-side demo and the UTS-ratio
ablation (docs/design.md §9). Scripts import these; no core module (losses, models, data,
geometry, evaluation, engine) does.
"""
