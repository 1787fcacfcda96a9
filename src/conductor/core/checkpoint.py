"""Reading a weights file without trusting it: every failure is one ConductorError.

``torch.load(weights_only=True)`` refuses pickled code, but a damaged, truncated or
foreign file still raises a zoo of exceptions (UnpicklingError, RuntimeError from the
zip reader, EOFError, KeyError for missing entries, shape mismatches when loading the
state dict). This module maps all of them to :class:`ConductorError` naming the file.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch

from conductor.core.errors import ConductorError

T = TypeVar("T")


def load_checkpoint(path: str | Path, what: str, train_hint: str) -> dict[str, Any]:
    """The checkpoint dict at ``path``, which must hold a ``state_dict``."""
    path = Path(path)
    if not path.exists():
        raise ConductorError(f"no {what} weights at {path}; run '{train_hint}'")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file
        raise ConductorError(f"{path}: not a {what} checkpoint ({type(exc).__name__})") from None
    if not isinstance(blob, dict) or not isinstance(blob.get("state_dict"), dict):
        raise ConductorError(f"{path}: not a {what} checkpoint (no state_dict)")
    return blob


def build_from(path: str | Path, what: str, build: Callable[[], T]) -> T:
    """``build()`` with any error from a checkpoint's contents (missing keys, wrong
    shapes or types) reported as the checkpoint's fault."""
    try:
        return build()
    except ConductorError:
        raise
    except Exception as exc:
        raise ConductorError(
            f"{path}: {what} checkpoint does not fit the model ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0][:200]})"
        ) from None
