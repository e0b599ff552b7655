"""Imitation data and its tools: the expert's dataset (``dataset``), DAgger rounds
(``dagger``) and the learned planner's bench (``bench``). Above ``dtccl.generation``: each
builds scenarios and drives them in the simulator."""
