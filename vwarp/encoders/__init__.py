"""Learned encoders of the terrain observation: the Sliced-Wasserstein Autoencoder (SWAE) of the paper.

See :mod:`vwarp.encoders.swae` (``python -m vwarp.encoders.swae --help`` trains one); shipped, frozen
encoders load with :func:`vwarp.encoders.swae.load_pretrained`.
"""

from .swae import SWAE, SWAEDecoder, SWAEEncoder, encode, load_pretrained, sliced_wasserstein

__all__ = ["SWAE", "SWAEDecoder", "SWAEEncoder", "encode", "load_pretrained", "sliced_wasserstein"]
