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



def _parent_file_error(p, option: str) -> str | None:
    """The error if the nearest existing parent of ``p`` is a file (so ``p`` cannot be created), else None."""
    for parent in p.parents:
        if parent.exists():
            return None if parent.is_dir() else f"{option} {p}: {parent} is a file, not a directory"
    return None


def output_file_error(path, option: str) -> str | None:
    """Why ``path`` cannot be written as a file (checked before long work, so that no result is lost at the
    end): an existing directory, or a file where a parent directory would have to be. None if it can."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        return f"{option} {path} is a directory; give a file name (e.g. {p / 'out'}{p.suffix or ''})"
    return _parent_file_error(p, option)


def output_dir_error(path, option: str) -> str | None:
    """Why ``path`` cannot be (or become) a directory: an existing file, or a file among its parents. None if it can."""
    from pathlib import Path

    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"{option} {path} is a file, not a directory"
    return _parent_file_error(p, option)
