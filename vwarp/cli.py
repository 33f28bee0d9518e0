"""What the command-line tools share."""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default appended, except where there is nothing to say: no default
    (``None``), an off switch (``False``), or a help text that states the default itself."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False, argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action)



def _dir_write_error(d, p, option: str) -> str | None:
    """Why nothing can be created in the existing directory ``d`` (for ``p``), found by creating and removing a
    scratch file there; None if something can."""
    import tempfile

    try:
        tempfile.NamedTemporaryFile(dir=d, prefix=".vwarp-write-check-").close()  # created and, on closing, deleted
    except OSError as e:
        return f"{option} {p}: cannot write in {d} ({e.strerror or e})"
    return None


def _parent_file_error(p, option: str) -> str | None:
    """The error if ``p`` cannot be created: its nearest existing parent is a file, or a directory nothing can be
    written in. None otherwise."""
    for parent in p.parents:
        if parent.exists():
            return _dir_write_error(parent, p, option) if parent.is_dir() else f"{option} {p}: {parent} is a file, not a directory"
    return None


def output_file_error(path, option: str, replace: bool = False) -> str | None:
    """Why ``path`` cannot be written as a file (checked before long work, so that no result is lost at the
    end): an existing directory, an existing file that cannot be written, or a place where it cannot be created
    (a file where a parent directory would have to be, a directory without write access). None if it can.
    ``replace``: the writer writes a temporary file beside ``path`` and renames it (e.g. a rollout file), which needs
    write access to the folder, not to an existing file."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        return f"{option} {path} is a directory; give a file name (e.g. {p / 'out'}{p.suffix or ''})"
    if replace and p.exists():
        return _dir_write_error(p.parent, p, option)
    if p.exists():
        try:
            open(p, "ab").close()  # opened for appending: the file stays as it is
        except OSError as e:
            return f"{option} {path} cannot be written ({e.strerror or e})"
        return None
    return _parent_file_error(p, option)


def output_dir_error(path, option: str) -> str | None:
    """Why ``path`` cannot be (or become) a directory to write in: an existing file, a directory without write
    access, or a file among its parents. None if it can."""
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{option} {path} is a file, not a directory"
    if p.is_dir():
        return _dir_write_error(p, p, option)
    return _parent_file_error(p, option)


def add_map_file_args(ap: argparse.ArgumentParser, what: str) -> None:
    """The options that say how to read an elevation-map file (:func:`vwarp.terrain.load_map`); ``what`` names
    the option that gives the file (e.g. ``"--terrain"``)."""
    ap.add_argument("--extent", default=None, metavar="SX,SY", help=f"size in metres of the map file of {what} (a GeoTIFF in a metric CRS gives its own)")
    ap.add_argument("--z-range", default=None, metavar="ZMIN,ZMAX", help=f"heights in metres of pixel values 0 and max (an image file of {what})")
    ap.add_argument("--map-layout", default=None, choices=("xy", "north-up"), help=f"how the rows of the map file of {what} lie: xy (rows along +x) or north-up (top row at +y, columns along +x); default north-up for TIFF, xy otherwise")
    ap.add_argument("--nodata-fill", type=float, default=None, metavar="Z", help=f"height in metres for cells without data in the map file of {what} (NaN or the GeoTIFF no-data value; default: refuse such maps)")


def parse_pair(text: str, name: str) -> tuple[float, float]:
    """``"A,B"`` as two finite floats; ``ValueError`` naming the option ``name`` otherwise."""
    import math

    try:
        a, b = (float(v) for v in str(text).split(","))
    except ValueError:
        raise ValueError(f"{name} must be two comma-separated numbers (e.g. 31.5,31.5), got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name} must be finite, got {text!r}")
    return a, b


def map_file_options(args) -> dict:
    """The :func:`vwarp.terrain.load_map` keyword arguments of the options of :func:`add_map_file_args`
    (``ValueError`` for a malformed pair); the keys of options not given are left out."""
    out = {}
    if args.extent is not None:
        out["extent"] = parse_pair(args.extent, "--extent")
    if args.z_range is not None:
        out["z_range"] = parse_pair(args.z_range, "--z-range")
    if args.map_layout is not None:
        out["layout"] = args.map_layout
    if args.nodata_fill is not None:
        out["nodata_fill"] = args.nodata_fill
    return out
