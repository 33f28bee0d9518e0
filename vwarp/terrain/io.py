"""Reading and writing elevation maps: ``.npy`` (heights in metres) and grayscale ``.png`` / ``.bmp``.

Array convention
----------------
The file's 2-D array is exactly :attr:`ElevationMap.heights <vwarp.terrain.elevation_map.ElevationMap.heights>`:
axis 0 runs along ``+x``, axis 1 along ``+y``. For an image this means **row r of the image is x index r**
(the top row is ``x = -size_x/2``, the bottom row ``x = +size_x/2``) and **column c is y index c** (the left
column is ``y = -size_y/2``). An image ``W`` pixels wide and ``H`` pixels high is an ``(H, W)`` map, and
``extent = (size_x, size_y)`` is the metric distance between the first and last vertex along each axis.

Images
------
Only single-channel grayscale images are accepted: 8-bit (``maxval = 255``; PNG or BMP) and 16-bit
(``maxval = 65535``; PNG). Pixel value ``p`` stands for the height ``z_min + p / maxval * (z_max - z_min)``
metres; image files do not record ``z_range``, so :func:`load_map` needs it and :func:`save_map` returns
the one it used. Colour, palette, alpha and 1-bit images are refused, not converted.

Nothing is clipped, filled or converted silently: bad input raises :class:`ValueError` naming the problem.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .elevation_map import ElevationMap

#: File extensions understood by :func:`load_map` / :func:`save_map`.
SUPPORTED_EXTENSIONS = (".npy", ".png", ".bmp")

_IMAGE_FORMAT = {".png": "PNG", ".bmp": "BMP"}
_MODES_8BIT = {"L"}
_MODES_16BIT = {"I;16", "I;16L", "I;16B", "I;16N"}


def _extension(path) -> str:
    ext = Path(os.fspath(path)).suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise ValueError(f"unsupported file extension {ext or '(none)'!r} of {os.fspath(path)!r}; use one of {SUPPORTED_EXTENSIONS}")
    return ext


def _check_extent(extent) -> tuple[float, float]:
    try:
        sx, sy = (float(v) for v in extent)
    except (TypeError, ValueError):
        raise ValueError(f"extent must be a pair (size_x, size_y) of metres, got {extent!r}") from None
    for name, v in (("size_x", sx), ("size_y", sy)):
        if not np.isfinite(v) or v <= 0.0:
            raise ValueError(f"extent {name} must be a positive finite length in metres, got {v}")
    return sx, sy


def _check_z_range(z_range) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in z_range)
    except (TypeError, ValueError):
        raise ValueError(f"z_range must be a pair (z_min, z_max) of metres, got {z_range!r}") from None
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"z_range must be finite, got ({lo}, {hi})")
    if not hi > lo:
        raise ValueError(f"z_range must have z_max > z_min (a positive height span), got ({lo}, {hi})")
    return lo, hi


def _check_heights(h: np.ndarray, source: str) -> np.ndarray:
    """Validate a raw height array (2-D, >= 2 x 2, real numbers, finite in float32); return it as float32."""
    if h.dtype.fields is not None or not (np.issubdtype(h.dtype, np.floating) or np.issubdtype(h.dtype, np.integer)):
        raise ValueError(f"{source}: heights must be real numbers (float or integer), got dtype {h.dtype}")
    if h.ndim != 2:
        raise ValueError(f"{source}: heights must be a 2-D array, got shape {h.shape}")
    if h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"{source}: map must be at least 2 x 2, got {h.shape[0]} x {h.shape[1]}")
    with np.errstate(over="ignore", invalid="ignore"):
        h32 = h.astype(np.float32)  # overflow to Inf is detected just below
    bad = ~np.isfinite(h32)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        what = "NaN/Inf" if not np.isfinite(h[i, j]) else "values beyond float32 range"
        raise ValueError(f"{source}: heights contain {int(bad.sum())} non-finite value(s) ({what}), first at index ({i}, {j})")
    return h32


def _read_npy(path: str) -> np.ndarray:
    try:
        with open(path, "rb") as f:
            h = np.load(f, allow_pickle=False)
            trailing = f.read(1)
    except FileNotFoundError:
        raise ValueError(f"cannot read {path!r}: no such file") from None
    except Exception as e:  # numpy raises ValueError / EOFError / OSError for truncated or corrupt files
        raise ValueError(f"cannot read {path!r}: not a valid (or a truncated) .npy file ({e})") from e
    if not isinstance(h, np.ndarray):
        raise ValueError(f"cannot read {path!r}: expected a single array, got {type(h).__name__}")
    if trailing:
        raise ValueError(f"cannot read {path!r}: unexpected data after the array (corrupt .npy file)")
    return h


def _read_image(path: str, ext: str) -> tuple[np.ndarray, int]:
    from PIL import Image, ImageFile

    if ImageFile.LOAD_TRUNCATED_IMAGES:
        # Pillow would silently fill a truncated image with zeros.
        raise ValueError("PIL.ImageFile.LOAD_TRUNCATED_IMAGES is set; refusing to read images that may be silently filled")
    try:
        with Image.open(path) as img:
            img.load()
            fmt, mode = img.format, img.mode
            pixels = np.array(img)
    except FileNotFoundError:
        raise ValueError(f"cannot read {path!r}: no such file") from None
    except Exception as e:  # Pillow raises OSError / SyntaxError / ValueError for corrupt or truncated data
        raise ValueError(f"cannot read {path!r}: not a valid (or a truncated) image file ({e})") from e
    if fmt != _IMAGE_FORMAT[ext]:
        raise ValueError(f"{path!r}: file content is {fmt}, but the extension says {_IMAGE_FORMAT[ext]}")
    if mode in _MODES_8BIT:
        maxval = 255
    elif mode in _MODES_16BIT or (mode == "I" and fmt == "PNG" and pixels.size and 0 <= pixels.min() and pixels.max() <= 65535):
        maxval = 65535  # Pillow may open 16-bit grayscale PNGs as mode "I"
    else:
        raise ValueError(
            f"{path!r}: image mode {mode!r} is not 8- or 16-bit single-channel grayscale "
            "(colour, palette, alpha and 1-bit images are refused; convert to grayscale explicitly)"
        )
    if pixels.ndim != 2:
        raise ValueError(f"{path!r}: image is not single-channel (array shape {pixels.shape})")
    return pixels, maxval


def load_map(path, extent, z_range=None) -> ElevationMap:
    """Read an elevation map from ``path`` (``.npy``, ``.png`` or ``.bmp``).

    Args:
        path: file path; the format is chosen by the (case-insensitive) extension.
        extent: ``(size_x, size_y)`` in metres, the distance between the first and the last vertex
            along x (array axis 0 / image rows) and y (array axis 1 / image columns).
        z_range: ``(z_min, z_max)`` in metres that pixel values ``0`` and ``maxval`` stand for. Required
            for images; must be ``None`` for ``.npy``, whose values already are heights in metres.

    Returns:
        The :class:`ElevationMap` (float32 heights in metres).

    Raises:
        ValueError: missing/unreadable/truncated file, unsupported extension, non-grayscale image,
            array not 2-D or smaller than 2 x 2, NaN/Inf heights, non-positive extent, missing or
            empty ``z_range`` (``z_max <= z_min``), or a ``z_range`` given for ``.npy``.
    """
    ext = _extension(path)
    path = os.fspath(path)
    sx, sy = _check_extent(extent)
    if ext == ".npy":
        if z_range is not None:
            raise ValueError(".npy files hold heights in metres; z_range must be None for them")
        heights = _check_heights(_read_npy(path), path)
    else:
        if z_range is None:
            raise ValueError(f"z_range=(z_min, z_max) in metres is required to load the image {path!r}")
        lo, hi = _check_z_range(z_range)
        pixels, maxval = _read_image(path, ext)
        _check_heights(pixels, path)  # shape checks
        heights = _check_heights(lo + pixels.astype(np.float64) / maxval * (hi - lo), path)
    return ElevationMap(heights, sx, sy)


def save_map(map: ElevationMap, path, z_range=None, bit_depth: int | None = None):
    """Write ``map`` to ``path`` (``.npy``, ``.png`` or ``.bmp``); see the module docstring for the layout.

    ``.npy`` stores the float32 heights in metres unchanged (exact round trip). Images store
    ``p = round((h - z_min) / (z_max - z_min) * maxval)``, so a round trip is within half a quantum,
    ``(z_max - z_min) / maxval / 2`` metres.

    Args:
        map: the elevation map.
        path: file path; its extension picks the format.
        z_range: ``(z_min, z_max)`` in metres for images (must be ``None`` for ``.npy``). Default: the
            map's own ``(min, max)``. A flat map (min == max == z) defaults to ``(z, z + 1)`` m, i.e. an
            all-zero image that loads back exactly with that z_range. Heights outside an explicit
            ``z_range`` raise instead of being clipped.
        bit_depth: 8 or 16 for PNG (default 16); BMP supports only 8 (the default).

    Returns:
        The ``(z_min, z_max)`` used for an image (pass it to :func:`load_map`), ``None`` for ``.npy``.

    Raises:
        ValueError: unsupported extension, bad ``z_range`` or ``bit_depth``, heights outside ``z_range``.
        TypeError: ``map`` is not an :class:`ElevationMap`.
        OSError: the file cannot be written (e.g. a missing directory).
    """
    if not isinstance(map, ElevationMap):
        raise TypeError(f"map must be an ElevationMap, got {type(map).__name__}")
    ext = _extension(path)
    path = os.fspath(path)
    h = map.heights
    if ext == ".npy":
        if z_range is not None or bit_depth is not None:
            raise ValueError(".npy files hold heights in metres; z_range and bit_depth must be None for them")
        with open(path, "wb") as f:
            np.save(f, np.ascontiguousarray(h, dtype=np.float32), allow_pickle=False)
        return None

    if bit_depth is None:
        bit_depth = 16 if ext == ".png" else 8
    if bit_depth not in (8, 16):
        raise ValueError(f"bit_depth must be 8 or 16, got {bit_depth}")
    if ext == ".bmp" and bit_depth != 8:
        raise ValueError("BMP grayscale maps are 8-bit only; use .png for 16-bit")
    hmin, hmax = float(h.min()), float(h.max())
    if z_range is None:
        lo, hi = (hmin, hmax) if hmax > hmin else (hmin, hmin + 1.0)
    else:
        lo, hi = _check_z_range(z_range)
        if hmin < lo or hmax > hi:
            raise ValueError(f"heights span [{hmin}, {hmax}] m, outside z_range [{lo}, {hi}] m (nothing is clipped)")
    maxval = 255 if bit_depth == 8 else 65535
    p = np.rint((h.astype(np.float64) - lo) / (hi - lo) * maxval)
    p = np.clip(p, 0, maxval)  # guards only against float round-off; the range was checked above
    from PIL import Image

    img = Image.fromarray(p.astype(np.uint8 if bit_depth == 8 else np.uint16))
    img.save(path, format=_IMAGE_FORMAT[ext])
    return (lo, hi)
