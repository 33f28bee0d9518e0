"""vwarp: a Warp-accelerated, differentiable simulator for wheeled robots on vertically challenging terrain."""

__version__ = "0.1.0"
