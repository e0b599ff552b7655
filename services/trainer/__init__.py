"""Training of the planner: imitation pretraining now, continual fine-tuning later."""
