"""Web viewer (viser): terrain levels, recorded or live vehicles, trajectories, plots, the curriculum.

Start it with ``python -m vwarp.view`` (see :mod:`vwarp.view`); use :class:`ViewerApp` from Python.
Modules: :mod:`.app` (the server, scene handles and GUI), :mod:`.scene` (terrain and vehicle meshes),
:mod:`.playback` (the frame clock), :mod:`.plots` (matplotlib images), :mod:`.sources` (run
directories, checkpoints, demo terrain).
"""

from __future__ import annotations

__all__ = ["ViewerApp", "Controller"]


def __getattr__(name):  # viser is imported only when the app is used
    if name in ("ViewerApp", "Controller"):
        from . import app

        return getattr(app, name)
    raise AttributeError(name)
