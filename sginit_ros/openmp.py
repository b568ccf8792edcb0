"""torch's OpenMP runtime (libgomp in the PyPI wheels), set for the engine's many small tensor ops."""
from __future__ import annotations

import os
import sys

ENGINE_SPIN_COUNT = "3000"


def limit_spinning() -> bool:
    """Before torch loads: libgomp's idle workers spin ENGINE_SPIN_COUNT rounds before they sleep,
    not libgomp's 300,000. Between the BA's small ops they otherwise spin on the cores that OpenCV's
    DIS threads need (the numbers do not change). A GOMP_SPINCOUNT the user set wins. Returns whether the setting can still act (libgomp reads it once, when torch loads)."""
    if "torch" in sys.modules:
        return False
    os.environ.setdefault("GOMP_SPINCOUNT", ENGINE_SPIN_COUNT)
    return True
