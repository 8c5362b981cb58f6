"""The optional extras a run may need, checked without importing them, so that a
refusal comes at once and the configuration layer stays light."""

from __future__ import annotations

import importlib.util

INSTALL_HINT = "pip install 'spanbo[picture]'"


def missing_library() -> str | None:
    """None when the picture can be drawn; else what to install (checked without
    importing scikit-image, so a refusal comes at once)."""
    if importlib.util.find_spec("skimage") is None:
        return f"needs scikit-image, which is not installed: {INSTALL_HINT}"
    return None
