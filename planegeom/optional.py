"""Optional packages, imported where they are needed, with the command that installs them when missing."""

from __future__ import annotations

import importlib

__all__ = ["import_optional"]


def import_optional(module: str, extra: str, purpose: str):
    """``importlib.import_module(module)``; when it cannot be imported (not installed, or a system library
    it links is missing), an ImportError saying what needs it and ``pip install 'planegeom[extra]'``."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise ImportError(f"{purpose} needs {module}: pip install 'planegeom[{extra}]' ({exc})") from exc
