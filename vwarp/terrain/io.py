"""Reading and writing elevation maps: ``.npy`` (heights in metres), grayscale ``.png`` / ``.bmp``, and
single-band (Geo)TIFF ``.tif`` / ``.tiff`` (heights in metres, the format of most real DEMs).

Array convention
----------------
:attr:`ElevationMap.heights <vwarp.terrain.elevation_map.ElevationMap.heights>` has axis 0 along ``+x`` and
axis 1 along ``+y``. How a file's 2-D array maps onto it is the *layout*:

* ``"xy"`` (the default for ``.npy``, ``.png`` and ``.bmp``): the file's array is exactly ``heights``. For an
  image this means **row r of the image is x index r** (the top row is ``x = -size_x/2``, the bottom row
  ``x = +size_x/2``) and **column c is y index c** (the left column is ``y = -size_y/2``). An image ``W``
  pixels wide and ``H`` pixels high is an ``(H, W)`` map.
* ``"north-up"`` (the default for TIFF, as GeoTIFF rasters and map pictures are drawn): the top row is the
  far edge ``y = +size_y/2``, rows run towards ``-y``, columns run along ``+x``. A raster ``W`` wide and
  ``H`` high is a ``(W, H)`` map; ``heights = raster[::-1, :].T``.

``extent = (size_x, size_y)`` is the metric distance between the first and last vertex along x and y.

Images
------
Only single-channel grayscale images are accepted: 8-bit (``maxval = 255``; PNG or BMP) and 16-bit
(``maxval = 65535``; PNG). Pixel value ``p`` stands for the height ``z_min + p / maxval * (z_max - z_min)``
metres; image files do not record ``z_range``, so :func:`load_map` needs it and :func:`save_map` returns
the one it used. Colour, palette, alpha and 1-bit images are refused, not converted.

TIFF and GeoTIFF
----------------
A TIFF holds heights (float16/32/64, or 16/32/64-bit integers; one band; overviews and masks of a
cloud-optimised GeoTIFF are skipped), so ``z_range`` is not used. Files are read with tifffile and its codecs
(imagecodecs): uncompressed, deflate, LZW, PackBits, ZSTD, LZMA, LERC and the other compressions GIS tools
write, with or without predictors, striped or tiled, classic or BigTIFF. A TIFF stored turned or mirrored
(an Orientation tag other than 1), one that claims more than :data:`MAX_TIFF_CELLS` samples, and photometric
interpretations other than min-is-black / min-is-white (whose samples are read as stored, as GDAL reads them)
are refused. Lossy compressions (JPEG, lossy LERC) are read as they decode. What the file's tags say is applied, and what they leave unknown is
refused rather than guessed:

* **Units.** Heights are metres unless the file names another unit (``VerticalUnitsGeoKey``, a vertical
  CRS such as NAVD88 height in US feet, or GDAL's band ``UNITTYPE``): feet and US survey feet are converted,
  unknown or contradicting units refused. GDAL's band scale and offset are applied (height = sample *
  scale + offset).
* **Extent.** With ``extent=None`` the pixel spacing (``ModelPixelScaleTag``, or an axis-aligned
  ``ModelTransformationTag``) gives it: ``((W - 1) * dx, (H - 1) * dy)`` for a north-up raster, in metres
  when the file names a known linear unit (``ProjLinearUnitsGeoKey``: metre, foot, US survey foot,
  kilometre) or a common metric projected CRS (UTM, LAEA, Web Mercator, ...). Geographic rasters (spacing
  in degrees) and files without a CRS need an explicit ``extent`` (or reprojecting first).
* **Orientation.** A north-up read (the default for TIFF) turns a south-up raster (positive row step) or
  one whose columns run west; a rotated or sheared raster is refused. ``layout="xy"`` takes the raster as
  stored.
* **No data.** Cells equal to the GDAL no-data value (``GDAL_NODATA``; ignored, as GDAL does, where the
  raster's type cannot hold it) or NaN are refused unless ``nodata_fill`` gives the height in metres to put
  there. The no-data value is taken as a sample of the raster's type (integers exactly, floats rounded to the
  raster's float type, as GDAL does). Tiles a sparse GeoTIFF leaves out count as no data (a file whose no-data
  value cannot stand for them is refused), and so do the cells a GDAL internal mask marks.

:func:`save_map` writes float32 heights in metres (deflate-compressed); a north-up file also gets the pixel scale, a tie point
(the world frame's origin at the map centre, PixelIsArea) and metric geo-keys, so that :func:`load_map`
(and GIS tools) read its placement back. An ``"xy"`` TIFF has no geo-tags.

Nothing is clipped, filled or converted silently: bad input raises :class:`ValueError` naming the problem.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .elevation_map import ElevationMap

#: File extensions understood by :func:`load_map` / :func:`save_map`.
SUPPORTED_EXTENSIONS = (".npy", ".png", ".bmp", ".tif", ".tiff")
#: How a file's 2-D array maps onto ``ElevationMap.heights`` (see the module docstring).
LAYOUTS = ("xy", "north-up")
_TIFF_EXTENSIONS = (".tif", ".tiff")

_IMAGE_FORMAT = {".png": "PNG", ".bmp": "BMP", ".tif": "TIFF", ".tiff": "TIFF"}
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


def _check_array(h: np.ndarray, source: str) -> None:
    """Validate a raw height array's type and shape: real numbers, 2-D, at least 2 x 2."""
    if h.dtype.fields is not None or not (np.issubdtype(h.dtype, np.floating) or np.issubdtype(h.dtype, np.integer)):
        raise ValueError(f"{source}: heights must be real numbers (float or integer), got dtype {h.dtype}")
    if h.ndim != 2:
        raise ValueError(f"{source}: heights must be a 2-D array, got shape {h.shape}")
    if h.shape[0] < 2 or h.shape[1] < 2:
        raise ValueError(f"{source}: map must be at least 2 x 2, got {h.shape[0]} x {h.shape[1]}")


def _check_heights(h: np.ndarray, source: str) -> np.ndarray:
    """Validate a raw height array (2-D, >= 2 x 2, real numbers, finite in float32); return it as float32."""
    _check_array(h, source)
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


# TIFF, GeoTIFF (1.1, OGC 19-008r4) and GDAL tags; GeoTIFF keys.
_TAG_PIXEL_SCALE = 33550
_TAG_TIEPOINT = 33922
_TAG_TRANSFORMATION = 34264
_TAG_GEO_KEYS = 34735
_TAG_GDAL_METADATA = 42112
_TAG_GDAL_NODATA = 42113
_TAG_ORIENTATION = 274
_KEY_MODEL_TYPE = 1024  # 1 projected, 2 geographic, 3 geocentric
_KEY_RASTER_TYPE = 1025  # 1 PixelIsArea, 2 PixelIsPoint
_KEY_PROJECTED_CRS = 3072
_KEY_PROJ_LINEAR_UNITS = 3076
_KEY_VERTICAL_CRS = 4096
_KEY_VERTICAL_UNITS = 4099
_UNIT_METRE = 9001
_MODEL_PROJECTED, _MODEL_GEOGRAPHIC = 1, 2
_US_FOOT = 1200.0 / 3937.0
#: Metres per unit of the EPSG linear units a GeoTIFF may name (metre, foot, US survey foot, kilometre).
_LINEAR_UNITS_M = {9001: 1.0, 9002: 0.3048, 9003: _US_FOOT, 9036: 1000.0}
#: Metres per unit of GDAL's band unit names (``UNITTYPE``).
_UNITTYPE_M = {"m": 1.0, "metre": 1.0, "meter": 1.0, "metres": 1.0, "meters": 1.0, "ft": 0.3048, "foot": 0.3048, "feet": 0.3048,
               "us survey foot": _US_FOOT, "ftus": _US_FOOT, "us-ft": _US_FOOT}
#: Vertical CRSs (EPSG) of known unit, metres per unit: NAVD88, EGM96, EGM2008, MSL, ODN, DHHN92/2016 heights (m);
#: NAVD88 (ftUS, ft) and NGVD29 (ftUS) heights.
_VERTICAL_CRS_M = {5703: 1.0, 5773: 1.0, 3855: 1.0, 5714: 1.0, 5701: 1.0, 5783: 1.0, 7837: 1.0, 6360: _US_FOOT, 8228: 0.3048, 5702: _US_FOOT}


def _metric_projected_crs(code: int) -> bool:
    """Whether the EPSG projected CRS ``code`` is one of the common metric ones (for files that name the CRS but
    not its unit): UTM zones of WGS 84, NAD83 and ETRS89, ETRS89 LAEA/LCC, Web Mercator, Lambert-93, British
    National Grid, GDA94/GDA2020 MGA, NZTM, Swiss LV95."""
    return (32601 <= code <= 32660 or 32701 <= code <= 32760 or 26901 <= code <= 26923 or 25828 <= code <= 25838
            or 28348 <= code <= 28358 or 7846 <= code <= 7859 or code in (3034, 3035, 3857, 2154, 27700, 2193, 2056))


def _check_layout(layout, ext: str) -> str:
    if layout is None:
        return "north-up" if ext in _TIFF_EXTENSIONS else "xy"
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
    return layout


def _check_nodata_fill(nodata_fill, ext: str) -> float | None:
    if nodata_fill is None:
        return None
    if ext not in (".npy", *_TIFF_EXTENSIONS):
        raise ValueError(f"nodata_fill applies to .npy and TIFF heights; {ext} images have no cells without data")
    try:
        fill = float(nodata_fill)
    except (TypeError, ValueError):
        fill = float("nan")
    if not np.isfinite(fill):
        raise ValueError(f"nodata_fill must be a finite height in metres, got {nodata_fill!r}")
    return fill


def _file_array_to_heights(a: np.ndarray, layout: str) -> np.ndarray:
    """The file's 2-D array (rows, columns) as ``heights`` (axis 0 along +x, axis 1 along +y)."""
    return a if layout == "xy" else a[::-1, :].T


def _heights_to_file_array(h: np.ndarray, layout: str) -> np.ndarray:
    """Inverse of :func:`_file_array_to_heights`."""
    return h if layout == "xy" else h.T[::-1, :]


def _tag_numbers(value, name: str, path: str) -> np.ndarray:
    """A numeric TIFF tag's value as a 1-D float64 array (tifffile gives a scalar for a count of 1);
    ValueError naming the file and the tag when it is not numbers (e.g. written as text)."""
    try:
        return np.atleast_1d(np.asarray(value, dtype=np.float64)).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{path!r}: malformed {name} {value!r} (not numbers)") from None


def _geo_keys(tags, path: str) -> dict[int, int]:
    """The GeoKeyDirectory's short-valued keys (those stored inline) as ``{key id: value}``."""
    d = tags.get(_TAG_GEO_KEYS)
    if d is None:
        return {}
    d = [int(v) for v in _tag_numbers(d, "GeoKeyDirectoryTag", path)]
    if len(d) < 4 or len(d) < 4 + 4 * d[3]:
        raise ValueError(f"{path!r}: the GeoKeyDirectory holds {len(d)} numbers, too few for its {d[3] if len(d) >= 4 else '?'} keys (corrupt GeoTIFF)")
    keys = {}
    for k in range(d[3]):
        key, location, _count, value = d[4 + 4 * k : 8 + 4 * k]
        if location == 0:
            keys[key] = value
    return keys


def _gdal_band_metadata(tags, path: str) -> dict[str, str]:
    """The first band's ``scale``, ``offset`` and ``unittype`` from GDAL's metadata tag (absent ones left out)."""
    text = tags.get(_TAG_GDAL_METADATA)
    if text is None:
        return {}
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(str(text).strip().strip("\x00"))
    except ET.ParseError as e:
        raise ValueError(f"{path!r}: unreadable GDAL metadata tag ({e})") from None
    out = {}
    for item in root.iter("Item"):
        role = (item.get("role") or "").lower()
        if role in ("scale", "offset", "unittype") and item.get("sample", "0") == "0":
            out[role] = (item.text or "").strip()
    return out


def _horizontal_unit(keys: dict) -> tuple[float | None, str | None]:
    """(metres per unit of the raster's map coordinates, or None; why it is unknown, or None)."""
    if keys.get(_KEY_MODEL_TYPE) == _MODEL_GEOGRAPHIC:
        return None, "its CRS is geographic: the pixel scale is in degrees, not metres (reproject it to a metric CRS)"
    if _KEY_PROJ_LINEAR_UNITS in keys:
        code = keys[_KEY_PROJ_LINEAR_UNITS]
        if code in _LINEAR_UNITS_M:
            return _LINEAR_UNITS_M[code], None
        return None, f"its linear unit is EPSG code {code}, which vwarp does not know"
    crs = keys.get(_KEY_PROJECTED_CRS)
    if crs is not None and _metric_projected_crs(crs):
        return 1.0, None
    if crs is not None:
        return None, f"its projected CRS EPSG:{crs} is not one whose unit vwarp knows, and the file does not name its linear unit"
    return None, "it names no projected CRS or linear unit, so the pixel scale's unit is unknown"


def _vertical_unit(keys: dict, band: dict, path: str) -> float | None:
    """Metres per stored height unit (after GDAL's scale and offset), None when the file names none;
    ValueError when it names one vwarp does not know, or several that contradict each other."""
    found = []
    if _KEY_VERTICAL_UNITS in keys:
        code = keys[_KEY_VERTICAL_UNITS]
        if code not in _LINEAR_UNITS_M:
            raise ValueError(f"{path!r}: the GeoTIFF's vertical unit is EPSG code {code}, which vwarp does not know; convert the heights to metres first")
        found.append(("VerticalUnitsGeoKey", _LINEAR_UNITS_M[code]))
    elif _KEY_VERTICAL_CRS in keys:
        code = keys[_KEY_VERTICAL_CRS]
        if code not in _VERTICAL_CRS_M:
            raise ValueError(f"{path!r}: the heights are in the vertical CRS EPSG:{code}, whose unit vwarp does not know; convert them to metres first")
        found.append((f"vertical CRS EPSG:{code}", _VERTICAL_CRS_M[code]))
    unit = band.get("unittype", "")
    if unit:
        if unit.lower() not in _UNITTYPE_M:
            raise ValueError(f"{path!r}: the heights are in {unit!r} (GDAL UNITTYPE), which vwarp does not know; convert them to metres first")
        found.append((f"UNITTYPE {unit!r}", _UNITTYPE_M[unit.lower()]))
    if len({f for _, f in found}) > 1:
        raise ValueError(f"{path!r}: the file names contradicting height units ({', '.join(n for n, _ in found)})")
    return found[0][1] if found else None


class _PagesError(ValueError):
    """A TIFF with other than one full-resolution image."""


def _sniff_format(path: str) -> str | None:
    """The format a file's first bytes name (for a clear message when a ``.tif`` is something else), or None."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return None
    for magic, name in ((b"\x89PNG", "PNG"), (b"BM", "BMP"), (b"\xff\xd8\xff", "JPEG"), (b"GIF8", "GIF"), (b"\x93NUMPY", "NPY")):
        if head.startswith(magic):
            return name
    return None


#: The most cells :func:`load_map` reads from one TIFF (a guard against files that claim a huge raster: a
#: few hundred bytes can declare terabytes of sparse tiles). Raise it to read a larger raster on purpose.
MAX_TIFF_CELLS = 1 << 28


class _TiffLog:
    """Collects what tifffile logs (it warns, e.g. on a tag it cannot parse, instead of raising) while reading."""

    def __enter__(self):
        import logging

        self.messages: list[str] = []
        self._logger = logging.getLogger("tifffile")
        self._handler = logging.Handler(logging.WARNING)
        self._handler.emit = lambda record: self.messages.append(record.getMessage())
        self._propagate = self._logger.propagate
        self._logger.addHandler(self._handler)
        self._logger.propagate = False  # vwarp says what matters in its own messages
        return self

    def __exit__(self, *exc):
        self._logger.removeHandler(self._handler)
        self._logger.propagate = self._propagate
        return False


def _read_tiff(path: str) -> tuple[np.ndarray, dict]:
    """Read a single-band TIFF (through tifffile): its raw array (rows, columns as stored) and what its tags say.

    The information dict has ``col_east`` and ``row_north`` (signed metres per column / row step towards +x
    (east) and +y (north); ``None`` without geo-placement, or when the unit is unknown: then ``extent_problem``
    says why), ``mirror_cols`` / ``mirror_rows`` (whether columns run west / rows run north), ``nodata`` (the
    GDAL no-data value as a value of the raster's type, or ``None``), ``masked`` (the cells GDAL internal masks mark
    as without data, a boolean array), ``z_scale``, ``z_offset`` (GDAL's: height = raw * scale + offset, before
    the unit) and ``z_unit`` (metres per height unit).
    """
    import tifffile

    if not os.path.isfile(path):
        raise ValueError(f"cannot read {path!r}: no such file")
    if not os.access(path, os.R_OK):
        raise ValueError(f"cannot read {path!r}: permission denied")
    try:
        with _TiffLog() as log, tifffile.TiffFile(path) as tif:
            # full-resolution images: not overviews (NewSubfileType bit 0) or masks (bit 2)
            full = [page for page in tif.pages if not int(page.subfiletype) & 0b101]
            if len(full) != 1:
                raise _PagesError(f"{path!r}: the TIFF holds {len(full)} full-resolution images (pages); expected one elevation raster")
            page = full[0]
            tags = {tag.code: tag.value for tag in page.tags.values()}
            samples, photometric = int(page.samplesperpixel), int(page.photometric)
            cells = int(np.prod(page.shape, dtype=np.float64))
            if cells > MAX_TIFF_CELLS:
                raise _PagesError(f"{path!r}: the TIFF claims a raster of {' x '.join(str(n) for n in page.shape)} samples, more than "
                                  f"vwarp.terrain.io.MAX_TIFF_CELLS = {MAX_TIFF_CELLS:,} (raise it to read a raster this large on purpose)")
            # GDAL leaves sparse tiles out of the file (offset and byte count 0); tifffile fills them with the page's no-data value
            sparse, fill = any(int(c) == 0 for c in page.databytecounts), page.nodata
            if any(int(c) == 0 and int(o) != 0 for o, c in zip(page.dataoffsets, page.databytecounts)):
                raise _PagesError(f"cannot read {path!r}: a tile or strip has an offset but no bytes (corrupt TIFF)")
            raw = masked = None
            if samples == 1:
                parsed = len(log.messages)  # (what it said of the tags is vwarp's to judge below)
                raw = page.asarray()
                if len(log.messages) > parsed:  # tifffile went on past a problem in the data: refuse rather than trust the array
                    raise _PagesError(f"cannot read {path!r}: tifffile reports {'; '.join(log.messages[parsed:])}")
                # GDAL internal masks (NewSubfileType 4, not of an overview): their zero cells hold no data
                masked = np.zeros(page.shape, bool)
                for mask in (p for p in tif.pages if int(p.subfiletype) & 0b101 == 0b100):
                    if tuple(mask.shape) != tuple(page.shape):
                        raise _PagesError(f"{path!r}: the TIFF's mask of {mask.shape} samples does not match its {page.shape} raster")
                    masked |= np.asarray(mask.asarray()) == 0
    except _PagesError:
        raise
    except tifffile.TiffFileError as e:
        other = _sniff_format(path)
        if other is not None:
            raise ValueError(f"{path!r}: file content is {other}, but the extension says TIFF") from None
        raise ValueError(f"cannot read {path!r}: not a valid (or a truncated) TIFF file ({e})") from e
    except Exception as e:  # tifffile and the codecs raise ValueError / OSError / codec errors for corrupt or truncated data
        missing_codec = isinstance(e, ImportError) or "imagecodecs" in str(e)
        hint = " (the imagecodecs package, a dependency of vwarp, decodes it: pip install imagecodecs)" if missing_codec else ""
        raise ValueError(f"cannot read {path!r}: not a valid (or a truncated, or an unsupported) TIFF file ({type(e).__name__}: {e}){hint}") from e
    dtype = np.dtype(raw.dtype) if raw is not None else None
    ok_type = dtype is not None and (dtype.kind == "f" or (dtype.kind in "iu" and dtype.itemsize >= 2))
    # photometric 1 (min-is-black) or 0 (min-is-white: the samples read as stored, as GDAL reads them); not 3 (a palette
    # of colour-map indices), RGB, CMYK, YCbCr, CFA sensor data, ...
    if samples != 1 or photometric not in (0, 1) or raw.ndim != 2 or not ok_type:
        try:
            kind = tifffile.PHOTOMETRIC(photometric).name
        except ValueError:
            kind = str(photometric)
        what = f"{samples} samples per pixel" if samples != 1 else f"photometric {kind}, {dtype} samples, array shape {raw.shape}"
        raise ValueError(
            f"{path!r}: the TIFF ({what}) is not a single band of float or 16/32/64-bit integer heights in metres "
            "(8-bit, colour, palette and multi-band TIFFs are refused: an 8-bit grayscale picture belongs in a .png "
            "with z_range; take one band of a multi-band raster first, e.g. gdal_translate -b 1)"
        )
    orientation = int(_tag_numbers(tags.get(_TAG_ORIENTATION, 1), "Orientation tag", path)[0])
    if orientation != 1:
        raise ValueError(f"{path!r}: the TIFF's Orientation tag is {orientation} (its rows or columns are stored turned or mirrored); "
                         "vwarp reads only orientation 1 (top-left, as GIS tools write): rewrite it first (e.g. gdal_translate)")
    keys = _geo_keys(tags, path)
    band = _gdal_band_metadata(tags, path)
    info = {"col_east": None, "row_north": None, "mirror_cols": False, "mirror_rows": False, "extent_problem": None, "nodata": None}
    try:
        info["z_scale"] = float(band.get("scale") or 1.0)
        info["z_offset"] = float(band.get("offset") or 0.0)
    except ValueError:
        raise ValueError(f"{path!r}: unreadable GDAL band scale/offset {band}") from None
    if not (np.isfinite(info["z_scale"]) and np.isfinite(info["z_offset"]) and info["z_scale"] != 0.0):
        raise ValueError(f"{path!r}: GDAL band scale {info['z_scale']} / offset {info['z_offset']} must be finite (and the scale non-zero)")
    z_unit = _vertical_unit(keys, band, path)
    h_unit = _horizontal_unit(keys)[0] if (_TAG_TRANSFORMATION in tags or _TAG_PIXEL_SCALE in tags) else None
    if z_unit is None and h_unit not in (None, 1.0):
        raise ValueError(
            f"{path!r}: the raster's map unit is {h_unit:g} m and the file does not say in which unit its heights are; "
            "convert them to metres (or record their unit, e.g. GDAL's band unit type) first"
        )
    info["z_unit"] = 1.0 if z_unit is None else z_unit
    # the no-data value applies with or without geo-placement
    text = tags.get(_TAG_GDAL_NODATA)
    text = None if text is None else str(text).strip().strip("\x00").strip()
    info["masked"] = masked
    if text:  # an empty value sets none
        try:
            info["nodata"] = _nodata_value(text, raw.dtype)
        except ValueError:
            raise ValueError(f"{path!r}: unreadable GDAL no-data value {text!r}") from None
    if sparse and not _nodata_mask(np.asarray([fill]).astype(raw.dtype), info["nodata"]).all():
        # the left-out cells would read as zeros (or another height) instead of as missing
        why = (f"its no-data value {text!r} cannot be a {raw.dtype} sample" if text else "it names no no-data value to read them as")
        raise ValueError(f"{path!r}: the TIFF leaves some tiles or strips out (sparse) and {why}; "
                         "write it without sparse tiles first (e.g. gdal_translate -co SPARSE_OK=FALSE)")
    # where the raster lies: a pixel scale (north-up unless its y scale is negative) or an affine transformation
    steps = None
    if _TAG_TRANSFORMATION in tags:
        t = [float(v) for v in _tag_numbers(tags[_TAG_TRANSFORMATION], "ModelTransformationTag", path)]
        if len(t) != 16 or not all(np.isfinite(t)):
            raise ValueError(f"{path!r}: malformed ModelTransformationTag {tags[_TAG_TRANSFORMATION]!r}")
        a, b, e, f = t[0], t[1], t[4], t[5]
        if b != 0.0 or e != 0.0:
            raise ValueError(f"{path!r}: the raster is rotated or sheared in its CRS (ModelTransformationTag); resample it to a north-up grid first")
        steps = (a, f)  # X change per column, Y change per row
    elif _TAG_PIXEL_SCALE in tags:
        scale = _tag_numbers(tags[_TAG_PIXEL_SCALE], "ModelPixelScaleTag", path)
        if scale.size < 2:
            raise ValueError(f"{path!r}: malformed ModelPixelScaleTag {tags[_TAG_PIXEL_SCALE]!r} (fewer than 2 numbers)")
        sx, sy = float(scale[0]), float(scale[1])
        steps = (sx, -sy)  # GeoTIFF: a positive y scale means rows run south
    if steps is None:
        info["extent_problem"] = "it has no GeoTIFF pixel scale or transformation"
        return raw, info
    col, row = steps
    if not (np.isfinite(col) and np.isfinite(row) and col != 0.0 and row != 0.0):
        raise ValueError(f"{path!r}: the GeoTIFF pixel spacing ({col}, {row}) is not finite and non-zero")
    info["mirror_cols"], info["mirror_rows"] = col < 0.0, row > 0.0
    unit, problem = _horizontal_unit(keys)
    if unit is None:
        info["extent_problem"] = problem
    else:
        info["col_east"], info["row_north"] = col * unit, row * unit
    return raw, info


def _nodata_value(text: str, dtype) -> np.generic | None:
    """GDAL's no-data value ``text`` as a sample of ``dtype``, or ``None`` where that type cannot hold it (GDAL then
    ignores it, e.g. -9999 in an unsigned raster) or where it is NaN (NaN cells are missing anyway). Integers are
    compared exactly (64-bit values included); a float value is rounded to the raster's float type, as GDAL does
    (a value within rounding of the type's largest finite one, as GDAL writes -FLT_MAX, is that one). ValueError
    for text that is not a number."""
    dtype = np.dtype(dtype)
    if dtype.kind in "iu":
        try:
            v = int(text)
        except ValueError:
            f = float(text)
            if not f.is_integer():
                return None
            v = int(f)
        limits = np.iinfo(dtype)
        return dtype.type(v) if limits.min <= v <= limits.max else None
    f = float(text)
    if np.isnan(f):
        return None
    top = float(np.finfo(dtype).max)
    if np.isfinite(f) and abs(f) > top:
        if abs(f) > top * (1.0 + 1e-6):
            return None
        f = float(np.copysign(top, f))
    with np.errstate(over="ignore"):
        return dtype.type(f)


def _nodata_mask(raw: np.ndarray, nodata) -> np.ndarray:
    """Cells without data: NaN, and those equal to ``nodata`` (a sample of the raster's type, from
    :func:`_nodata_value`; ``None``: none)."""
    missing = np.isnan(raw) if np.issubdtype(raw.dtype, np.floating) else np.zeros(raw.shape, bool)
    if nodata is None:
        return missing
    return missing | (raw == nodata)


def _fill_nodata(heights: np.ndarray, missing: np.ndarray, nodata, nodata_fill, path: str, masked: bool = False) -> np.ndarray:
    """``heights`` (m) with the ``missing`` cells set to ``nodata_fill`` m; refused if it is ``None``."""
    if not missing.any():
        return heights
    r, c = np.argwhere(missing)[0]
    if nodata_fill is None:
        what = f"the no-data value {nodata:g} or NaN" if nodata is not None else "NaN"
        if masked:
            what += " or are masked out (the TIFF's mask)"
        raise ValueError(
            f"{path!r}: {int(missing.sum())} of {missing.size} cells hold {what} (first at row {r}, column {c} of the file); "
            "pass nodata_fill=<height in m> to fill them"
        )
    out = heights.astype(np.float64)
    out[missing] = nodata_fill
    return out


def _tiff_heights(raw: np.ndarray, info: dict, nodata_fill, layout: str, path: str) -> np.ndarray:
    """A TIFF's raw samples as heights in metres, as stored (rows, columns): GDAL's scale and offset and the
    height unit applied, no-data cells filled; a north-up read also turns south-up or east-to-west rasters."""
    missing = _nodata_mask(raw, info["nodata"]) | info["masked"]
    if (info["z_scale"], info["z_offset"], info["z_unit"]) != (1.0, 0.0, 1.0):
        with np.errstate(invalid="ignore"):
            raw = (raw.astype(np.float64) * info["z_scale"] + info["z_offset"]) * info["z_unit"]
    h = _fill_nodata(raw, missing, info["nodata"], nodata_fill, path, masked=bool(info["masked"].any()))
    if layout == "north-up":
        h = h[::-1, :] if info["mirror_rows"] else h
        h = h[:, ::-1] if info["mirror_cols"] else h
    return h


def _tiff_extent(raw_shape, info: dict, layout: str, path: str) -> tuple[float, float]:
    """The extent ``(size_x, size_y)`` in m from a GeoTIFF's pixel spacing."""
    if info["extent_problem"] is not None:
        raise ValueError(
            f"cannot take the extent of {path!r} from its geo-tags: {info['extent_problem']}; give the map's size in metres "
            "(extent=(size_x, size_y); --extent SX,SY on the command line)"
        )
    rows, cols = raw_shape
    size_cols, size_rows = (cols - 1) * abs(info["col_east"]), (rows - 1) * abs(info["row_north"])
    return (size_cols, size_rows) if layout == "north-up" else (size_rows, size_cols)


def load_map(path, extent=None, z_range=None, layout=None, nodata_fill=None) -> ElevationMap:
    """Read an elevation map from ``path`` (``.npy``, ``.png``, ``.bmp``, ``.tif`` or ``.tiff``).

    Args:
        path: file path; the format is chosen by the (case-insensitive) extension.
        extent: ``(size_x, size_y)`` in metres, the distance between the first and the last vertex
            along x and y. Required, except for a GeoTIFF whose pixel scale is in metres, which gives
            it when ``extent`` is ``None`` (an explicit ``extent`` wins).
        z_range: ``(z_min, z_max)`` in metres that pixel values ``0`` and ``maxval`` stand for. Required
            for ``.png`` / ``.bmp``; must be ``None`` for ``.npy`` and TIFF, whose values already are
            heights in metres.
        layout: ``"xy"`` (the file's array is ``heights``: rows along +x) or ``"north-up"`` (top row at
            +y, columns along +x); default ``"north-up"`` for TIFF, ``"xy"`` otherwise (module docstring).
        nodata_fill: height in metres for cells without data (NaN, or a TIFF's GDAL no-data value);
            ``None`` (default) refuses such maps. Not for ``.png`` / ``.bmp`` (images have no such cells).

    Returns:
        The :class:`ElevationMap` (float32 heights in metres).

    Raises:
        ValueError: missing/unreadable/truncated file, unsupported extension, non-grayscale image,
            array not 2-D or smaller than 2 x 2, NaN/Inf heights (or no-data cells without
            ``nodata_fill``), non-positive extent, missing extent (and no metric GeoTIFF pixel scale),
            missing or empty ``z_range`` (``z_max <= z_min``), a ``z_range`` given for ``.npy`` / TIFF,
            an unknown layout, a GeoTIFF whose height unit is unknown, or a rotated raster.
    """
    ext = _extension(path)
    path = os.fspath(path)
    layout = _check_layout(layout, ext)
    nodata_fill = _check_nodata_fill(nodata_fill, ext)
    if extent is not None:
        extent = _check_extent(extent)
    if ext in (".npy", *_TIFF_EXTENSIONS):
        if z_range is not None:
            raise ValueError(f"{ext} files hold heights in metres; z_range must be None for them")
        if ext == ".npy":
            raw = _read_npy(path)
            _check_array(raw, path)
            if extent is None:
                raise ValueError(f"extent=(size_x, size_y) in metres is required to load {path!r}")
            raw = _fill_nodata(raw, _nodata_mask(raw, None), None, nodata_fill, path)
        else:
            raw, info = _read_tiff(path)
            _check_array(raw, path)
            if extent is None:
                extent = _tiff_extent(raw.shape, info, layout, path)
            raw = _tiff_heights(raw, info, nodata_fill, layout, path)
        heights = _check_heights(raw, path)
    else:
        if z_range is None:
            raise ValueError(f"z_range=(z_min, z_max) in metres is required to load the image {path!r}")
        if extent is None:
            raise ValueError(f"extent=(size_x, size_y) in metres is required to load {path!r}")
        lo, hi = _check_z_range(z_range)
        pixels, maxval = _read_image(path, ext)
        _check_array(pixels, path)
        heights = _check_heights(lo + pixels.astype(np.float64) / maxval * (hi - lo), path)
    heights = np.ascontiguousarray(_file_array_to_heights(heights, layout))
    return ElevationMap(heights, *extent)


def save_map(map: ElevationMap, path, z_range=None, bit_depth: int | None = None, layout=None):
    """Write ``map`` to ``path`` (``.npy``, ``.png``, ``.bmp``, ``.tif`` or ``.tiff``); see the module docstring.

    ``.npy`` and TIFF store the float32 heights in metres unchanged (exact round trip); a north-up TIFF
    also stores the GeoTIFF pixel scale, a tie point (the world frame's origin at the map centre) and
    metric geo-keys, so :func:`load_map` needs no ``extent`` for it. Images store
    ``p = round((h - z_min) / (z_max - z_min) * maxval)``, so a round trip is within half a quantum,
    ``(z_max - z_min) / maxval / 2`` metres.

    Args:
        map: the elevation map.
        path: file path; its extension picks the format.
        z_range: ``(z_min, z_max)`` in metres for images (must be ``None`` for ``.npy`` and TIFF). Default:
            the map's own ``(min, max)``. A flat map (min == max == z) defaults to ``(z, z + 1)`` m, i.e. an
            all-zero image that loads back exactly with that z_range. Heights outside an explicit
            ``z_range`` raise instead of being clipped.
        bit_depth: 8 or 16 for PNG (default 16); BMP supports only 8 (the default).
        layout: ``"xy"`` or ``"north-up"``, as for :func:`load_map` (the same defaults).

    Returns:
        The ``(z_min, z_max)`` used for an image (pass it to :func:`load_map`), ``None`` for ``.npy`` and TIFF.

    Raises:
        ValueError: unsupported extension, bad ``z_range``, ``bit_depth`` or ``layout``, heights outside ``z_range``.
        TypeError: ``map`` is not an :class:`ElevationMap`.
        OSError: the file cannot be written (e.g. a missing directory).
    """
    if not isinstance(map, ElevationMap):
        raise TypeError(f"map must be an ElevationMap, got {type(map).__name__}")
    ext = _extension(path)
    path = os.fspath(path)
    layout = _check_layout(layout, ext)
    h = _heights_to_file_array(map.heights, layout)
    if ext in (".npy", *_TIFF_EXTENSIONS):
        if z_range is not None or bit_depth is not None:
            raise ValueError(f"{ext} files hold heights in metres; z_range and bit_depth must be None for them")
        a = np.ascontiguousarray(h, dtype=np.float32)
        if ext == ".npy":
            with open(path, "wb") as f:
                np.save(f, a, allow_pickle=False)
        else:
            _write_tiff(path, a, map, layout)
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


def _write_tiff(path: str, a: np.ndarray, map: ElevationMap, layout: str) -> None:
    """Write the float32 raster ``a`` (deflate-compressed); a north-up raster gets the GeoTIFF tags that place it in metres."""
    import tifffile

    tags = []  # (code, TIFF type: 12 DOUBLE, 3 SHORT; count, value, write once)
    if layout == "north-up":
        dx, dy = map.cell_x, map.cell_y
        tags.append((_TAG_PIXEL_SCALE, 12, 3, (dx, dy, 0.0), True))
        # Raster point (0, 0) (the corner of the first pixel, PixelIsArea) in the world frame (origin at the map centre).
        tags.append((_TAG_TIEPOINT, 12, 6, (0.0, 0.0, 0.0, -0.5 * map.size_x - 0.5 * dx, 0.5 * map.size_y + 0.5 * dy, 0.0), True))
        keys = [(_KEY_MODEL_TYPE, _MODEL_PROJECTED), (_KEY_RASTER_TYPE, 1), (_KEY_PROJ_LINEAR_UNITS, _UNIT_METRE), (_KEY_VERTICAL_UNITS, _UNIT_METRE)]
        directory = [1, 1, 0, len(keys)] + [v for key, value in keys for v in (key, 0, 1, value)]
        tags.append((_TAG_GEO_KEYS, 3, len(directory), tuple(directory), True))
    tifffile.imwrite(path, a, photometric="minisblack", compression="zlib", metadata=None, extratags=tags)


def file_sha256(path) -> str:
    """The SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class MapFile:
    """An elevation-map file and how to read it (:func:`load_map`'s arguments), with its SHA-256.

    What a training run records of a map it trains on (``python -m vwarp.train --train-map``), so that
    resuming, evaluating or viewing the run reads the same map — or refuses a file that changed since.
    Build one with :meth:`open`; ``path`` is absolute, ``extent`` (m) is the one used (also when a
    GeoTIFF gave it), ``z_range`` (m), ``layout`` and ``nodata_fill`` (m) as passed to :func:`load_map`.
    """

    path: str
    extent: tuple[float, float]
    z_range: tuple[float, float] | None = None
    layout: str | None = None
    nodata_fill: float | None = None
    sha256: str = ""

    @classmethod
    def open(cls, path, extent=None, z_range=None, layout=None, nodata_fill=None) -> tuple["MapFile", ElevationMap]:
        """Load ``path`` with :func:`load_map` (same arguments and errors); returns the record and the map."""
        path = os.path.abspath(os.fspath(path))
        if not os.path.isfile(path):
            raise ValueError(f"cannot read {path!r}: no such file")
        digest = file_sha256(path)
        m = load_map(path, extent=extent, z_range=z_range, layout=layout, nodata_fill=nodata_fill)
        z = None if z_range is None else tuple(float(v) for v in z_range)
        fill = None if nodata_fill is None else float(nodata_fill)
        return cls(path, (float(m.size_x), float(m.size_y)), z, layout, fill, digest), m

    def load(self) -> ElevationMap:
        """Read the map again; raises ``ValueError`` if the file is gone or its bytes changed."""
        if not os.path.isfile(self.path):
            raise ValueError(f"the map file {self.path!r} is gone")
        if file_sha256(self.path) != self.sha256:
            raise ValueError(f"the map file {self.path!r} changed since it was recorded (SHA-256 differs); restore it or start a new run")
        return load_map(self.path, extent=self.extent, z_range=self.z_range, layout=self.layout, nodata_fill=self.nodata_fill)

    def to_dict(self) -> dict:
        """Plain JSON-able data (for ``config.json``)."""
        return {"path": self.path, "extent": list(self.extent), "z_range": None if self.z_range is None else list(self.z_range), "layout": self.layout, "nodata_fill": self.nodata_fill, "sha256": self.sha256}

    @classmethod
    def from_dict(cls, d: dict) -> "MapFile":
        """Inverse of :meth:`to_dict`."""
        try:
            z = d.get("z_range")
            return cls(str(d["path"]), tuple(float(v) for v in d["extent"]), None if z is None else tuple(float(v) for v in z), d.get("layout"), d.get("nodata_fill"), str(d["sha256"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"malformed map-file record {d!r}: {e}") from None
