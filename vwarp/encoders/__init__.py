"""Learned encoders of the terrain observation: the Sliced-Wasserstein Autoencoder (SWAE) of the paper.

See :mod:`vwarp.encoders.swae` (``python -m vwarp.encoders.swae --help`` trains one); shipped, frozen
encoders load with :func:`vwarp.encoders.swae.load_pretrained`.
"""

__all__ = ["SWAE", "SWAEDecoder", "SWAEEncoder", "encode", "load_pretrained", "sliced_wasserstein"]


def __getattr__(name):
    # imported on first use, so that ``python -m vwarp.encoders.swae`` does not find the module loaded already
    if name in __all__:
        from . import swae

        return getattr(swae, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
