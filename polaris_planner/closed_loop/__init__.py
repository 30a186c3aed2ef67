"""Closed-loop training (DAgger): the network rolled out in procedural worlds, its states labelled by
the worlds' any-state expert, the data set grown and the network trained again (docs/closed_loop.md).
Plain torch/numpy: the rollouts use the devkit-free parts of the planner (features, top mode,
trajectory conversion, the two-stage tracker's replay)."""
