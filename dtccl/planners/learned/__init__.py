"""The learned planner: PLUTO-style features, model, checkpoints and the planner adapter.

``batch_keys`` fixes the tensor contract between the feature builder, the dataset, the model
and the trainer; read it first.
"""
