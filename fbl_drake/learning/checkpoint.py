"""Atomic checkpoints, loaded without executing code (torch ``weights_only=True``)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from fbl_drake import checks

FORMAT = "fbl-drake-checkpoint-1"


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any]) -> None:
    """Write ``state`` to ``path`` atomically: a temporary file in the same folder, then a
    rename, so an interruption leaves either the old or the new checkpoint, never half."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save({"format": FORMAT, **state}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises:
        FileNotFoundError: if ``path`` does not exist.
        ConfigError: if the file is not a readable fbl-drake checkpoint (corrupt,
            truncated, or holding objects that would need code to be executed).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several types for corrupt files
        raise checks.ConfigError(
            f"checkpoint {path} is corrupt or not a plain-data checkpoint: {error}"
        ) from error
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise checks.ConfigError(
            f"{path} is not an fbl-drake checkpoint (format {FORMAT!r} expected)"
        )
    return state
