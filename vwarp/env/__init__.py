"""The navigation task: observations (robot-centred elevation patches), reward, termination, and the
batched rsl-rl ``VecEnv`` (:class:`TerrainNavEnv`)."""
