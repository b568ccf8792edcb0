"""The checkpoints the package carries (package data under sginit_ros/models/), and the one an
empty `init.priors_path` means."""
from __future__ import annotations

from pathlib import Path

MODELS = Path(__file__).resolve().parent.parent / "models"
DEMO_PRIORS = MODELS / "demo_priors.pt"  # trained on rendered drives (scripts/train_demo_priors.sh)
DEFAULT_PRIORS = DEMO_PRIORS  # what the priors modes use unless told otherwise


def resolve_priors_path(path: str) -> str:
    """path itself, or the shipped default checkpoint for an empty one."""
    return path or str(DEFAULT_PRIORS)
