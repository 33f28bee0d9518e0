"""Learning: the paper's actor-critic for rsl-rl, episode scores for the curriculum, training entry point."""
