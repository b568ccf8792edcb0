"""Returning freed heap memory to the OS (glibc's malloc_trim through ctypes)."""
import platform
import threading

import numpy as np
import pytest

from sginit_ros.ros.allocator import release_free_memory


def _rss_kb() -> int:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_memory_a_thread_freed_goes_back_to_the_os():
    # the node's pattern: frame-sized buffers in a worker thread's arena, small long-lived
    # objects between them; glibc keeps the freed buffers' pages until trimmed
    keep, rss = [], {}

    def work():
        buffers = []
        for _ in range(300):
            buffers.append(np.ones(100_000, np.uint8))
            keep.append(np.ones(16))
        rss["full"] = _rss_kb()
        del buffers[:]
        rss["freed"] = _rss_kb()
        rss["trimmed"] = release_free_memory()
        rss["after"] = _rss_kb()

    thread = threading.Thread(target=work)
    thread.start()
    thread.join()
    assert rss["trimmed"] is True
    buffers_kb = 300 * 100_000 / 1024
    assert rss["freed"] - rss["after"] > 0.5 * buffers_kb, rss
