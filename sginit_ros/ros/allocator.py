"""Handing freed heap memory back to the OS in the node's long runs.

The frames' buffers (hundreds of kB each: images, flows) are allocated in one
thread and freed in another, between long-lived small objects (retired
keyframes, Path poses). glibc then keeps the freed holes: vo_node's RSS grew
~20-100 MB from 500 to 2000 frames while Python's own heap grew 3.6 MB
(tracemalloc). malloc_trim(0) returns the free pages of every arena, holes
included, without changing how anything is allocated (docs/RESULTS.md, vo_node)."""
from __future__ import annotations

import ctypes
import ctypes.util


def _libc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return libc if libc is not None and hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


_LIBC = _libc()


def release_free_memory() -> bool:
    """malloc_trim(0): whether memory went back to the OS (False where there is no glibc)."""
    return bool(_LIBC.malloc_trim(0)) if _LIBC is not None else False
