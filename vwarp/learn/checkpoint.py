"""Checkpoints that hold only tensors and plain data, loaded with ``torch.load(weights_only=True)``.

rsl-rl's ``OnPolicyRunner.load`` unpickles with ``weights_only=False``, which runs arbitrary code from a
file someone sent you. vwarp's checkpoints (resume, evaluate, view, export) are written and read here:
a file that needs anything beyond tensors, numbers, strings, lists and dicts is refused.
"""

from __future__ import annotations

import io
import os
import pickle
import zipfile
from pathlib import Path

import torch

FORMAT = "vwarp-checkpoint/1"


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (unsafe, corrupt, or not a vwarp checkpoint)."""


def save_checkpoint(path, payload: dict) -> Path:
    """Write ``payload`` (tensors and plain data only) to ``path`` atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = dict(payload)
    blob["format"] = FORMAT
    buf = io.BytesIO()
    torch.save(blob, buf)
    # check that the file will load safely before it replaces anything
    try:
        torch.load(io.BytesIO(buf.getvalue()), weights_only=True, map_location="cpu")
    except Exception as e:  # pragma: no cover - a programming error in what we save
        raise CheckpointError(f"refusing to write a checkpoint that would not load with weights_only=True: {e}") from e
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def load_checkpoint(path, map_location="cpu") -> dict:
    """Read a vwarp checkpoint with ``weights_only=True``; raises :class:`CheckpointError` with a clear message."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file at {path}")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(f"cannot read checkpoint {path}: the file is corrupt or truncated, or not a PyTorch checkpoint (not a zip archive)")
    with zipfile.ZipFile(path) as z:
        if any(n.endswith("/constants.pkl") or "/code/" in n for n in z.namelist()):
            raise CheckpointError(
                f"{path} is a TorchScript export (the deployment policy of python -m vwarp.train's export/), not a "
                "training checkpoint: pass the run directory or one of its checkpoints/model_N.pt"
            )
    try:
        blob = torch.load(path, weights_only=True, map_location=map_location)
    except pickle.UnpicklingError as e:
        raise CheckpointError(
            f"refusing to load {path}: it contains Python objects other than tensors and plain data, "
            f"which could run arbitrary code when unpickled (torch.load weights_only=True said: {str(e).splitlines()[0]})"
        ) from e
    except Exception as e:
        said = str(e).split("Re-running `torch.load`")[0].strip().splitlines()[0] if str(e).strip() else ""
        raise CheckpointError(f"cannot read checkpoint {path}: the file is corrupt or not a PyTorch checkpoint ({type(e).__name__}: {said})") from e
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a vwarp checkpoint (format tag {blob.get('format') if isinstance(blob, dict) else type(blob).__name__!r})")
    return blob
