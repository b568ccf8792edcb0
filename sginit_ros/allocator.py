"""How the process's C heap (glibc malloc, which torch and OpenCV allocate from) treats the
engine's large, short-lived buffers.

- reuse_freed_memory(): the BA allocates and frees tensors of several MB per Gauss-Newton step
  ((E, h, w, 2, 6) Jacobians: 8 MB for a 44-edge window). glibc hands out such blocks with a
  fresh mmap whose pages fault in zeroed, and unmaps them again on free, or trims them off the
  heap top, a page fault per page per step. Kept in the heap they are reused. Called by
  VisualOdometry.
- release_free_memory(): malloc_trim(0) hands the free pages back. The frames' buffers
  (hundreds of kB each: images, flows) are allocated in one thread and freed in another,
  between long-lived small objects (retired keyframes, Path poses); glibc then keeps the freed
  holes, and a long run's RSS grows though Python's own heap does not. vo_node calls it on a
  timer.

Both are no-ops where there is no glibc."""
from __future__ import annotations

import ctypes
import ctypes.util

# mallopt parameters (malloc.h)
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 64 << 20  # blocks below this come from the heap (a global BA's largest are ~150 MB)
TRIM_THRESHOLD_BYTES = 128 << 20  # free heap top kept before it goes back to the OS unasked


def _libc():
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return libc if libc is not None and hasattr(libc, "malloc_trim") else None
    except OSError:
        return None


_LIBC = _libc()
_tuned = False


def reuse_freed_memory() -> bool:
    """Keep freed blocks below MMAP_THRESHOLD_BYTES in the heap for reuse (once per process;
    setting either threshold turns glibc's adaptive one off, so both are set). Returns whether
    the allocator is tuned."""
    global _tuned
    if _LIBC is None or not hasattr(_LIBC, "mallopt"):  # (release_free_memory needs only malloc_trim)
        return False
    if not _tuned:
        _tuned = bool(_LIBC.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
            _LIBC.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))
    return _tuned


def release_free_memory() -> bool:
    """malloc_trim(0): whether memory went back to the OS (False where there is no glibc)."""
    return bool(_LIBC.malloc_trim(0)) if _LIBC is not None else False
