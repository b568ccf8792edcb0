"""Where a run's results go, the same rule for `sginit run`, `demo`, `bench` and vo_node: a new
folder ROOT/KIND-YYYYmmdd-HHMMSS (-N when that exists) with ROOT/latest pointing at it, or an
explicit folder the user named, which must be new or empty unless they allow overwriting.
Nothing is ever overwritten without asking."""
from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from sginit_ros.data.frame import DataError

LATEST = "latest"


def new_results_folder(root: str | Path, kind: str) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    stem = f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}"
    folder, n = root / stem, 1
    while True:
        try:
            folder.mkdir()
            break
        except FileExistsError:
            folder, n = root / f"{stem}-{n}", n + 1
    _point_latest(root, folder.name)
    return folder


def _point_latest(root: Path, name: str) -> None:
    link = root / LATEST
    if link.exists() and not link.is_symlink():
        return  # (a folder of the user's own called latest: left alone)
    tmp = root / f".{LATEST}.{os.getpid()}"
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(name)  # relative: the root can move
    os.replace(tmp, link)


def explicit_folder(out: str | Path, force: bool = False) -> Path:
    """The folder the user named: created, or emptied with force; a non-empty one is refused."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise DataError(f"output {out} exists and is not a folder")
    if out.exists() and any(out.iterdir()):
        if not force:
            raise DataError(f"output folder {out} is not empty; pass --force to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def results_folder(out: str | Path | None, root: str | Path, kind: str, force: bool = False) -> Path:
    """explicit_folder(out) when given, else new_results_folder(root, kind)."""
    return explicit_folder(out, force) if out is not None else new_results_folder(root, kind)
