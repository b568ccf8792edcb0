"""Reading weight files as data: torch.load(weights_only=True), with one plain line for
every way a file can be wrong (missing, empty, truncated, not a PyTorch file, or holding
Python objects that loading would run). No library text is passed through."""
from __future__ import annotations

import argparse
import pickle
import re
import warnings
import zipfile
from pathlib import Path

import torch

from sginit_ros.data.frame import DataError


class PriorsError(DataError):
    """A priors file is missing, unreadable or of the wrong kind (the message names it)."""


class _LightningAttributeDict(dict):
    """Stands in for Lightning's hyper-parameter dict so a .ckpt can be read as data."""


def _stub(module: str, name: str):
    cls = type(name, (_LightningAttributeDict,), {})
    cls.__module__ = module
    cls.__qualname__ = name
    return cls


# harmless containers that Lightning checkpoints pickle beside the weights
_SAFE_CONTAINERS = [argparse.Namespace] + [
    _stub(m, "AttributeDict") for m in ("pytorch_lightning.utilities.parsing", "lightning.fabric.utilities.data",
                                        "lightning_fabric.utilities.data", "lightning.pytorch.utilities.parsing")]
_GLOBAL = re.compile(r"GLOBAL ([\w.]+)")


def _kind(head: bytes) -> str:
    """'zip' (torch.save's format), 'pickle' (the legacy one, or a bare pickle) or 'other'."""
    if head.startswith(b"PK\x03\x04"):
        return "zip"
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "pickle"
    return "other"


def read_state_file(path: str | Path) -> dict:
    """torch.load a file as data only, with one clear error for anything else."""
    path = Path(path)
    if not path.is_file():
        raise PriorsError(f"priors file {path} does not exist")
    try:
        with path.open("rb") as f:
            head = f.read(8)
    except OSError as exc:
        raise PriorsError(f"priors file {path} cannot be read: {exc.strerror or exc}") from None
    if not head:
        raise PriorsError(f"priors file {path} is empty")
    kind = _kind(head)
    if kind == "other":
        raise PriorsError(f"{path}: not a PyTorch weights file (neither torch.save's zip archive nor a pickle)")
    if kind == "zip" and not zipfile.is_zipfile(path):
        raise PriorsError(f"{path}: truncated or corrupt PyTorch file (its zip archive is incomplete)")
    try:
        with torch.serialization.safe_globals(_SAFE_CONTAINERS), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # (torch's notes on pickle protocols: not the user's concern)
            obj = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        found = _GLOBAL.search(str(exc))
        if found:
            raise PriorsError(f"{path}: refused: it holds a Python object ({found.group(1)}) besides weights, "
                              "and loading it could run code") from None
        raise PriorsError(f"{path}: refused: torch cannot read it as weights only (it holds Python objects, or "
                          "is corrupt), and loading it unrestricted could run code") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, IndexError):
        raise PriorsError(f"{path}: truncated or corrupt PyTorch file") from None
    if not isinstance(obj, dict):
        raise PriorsError(f"{path}: expected a dict of tensors, found {type(obj).__name__}")
    return obj
