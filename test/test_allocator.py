"""The C heap: freed blocks kept for reuse (mallopt), and freed memory handed back to the OS
(malloc_trim), both glibc's through ctypes."""
import platform
import resource
import threading

import numpy as np
import pytest

from sginit_ros.allocator import release_free_memory, reuse_freed_memory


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


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_blocks_freed_after_a_bursty_step_are_reused_without_page_faults():
    # a BA step's pattern: a dozen MB-sized tensors live at once, all freed at the end. glibc's
    # default trims the freed heap top, so every step faults the pages in again (~6.7k of these
    # 24.6k pages per burst, measured without the call)
    assert reuse_freed_memory() is True

    def burst():
        buffers = [np.ones(1 << 20) for _ in range(12)]  # 8 MB each
        del buffers

    burst()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        burst()
    per_burst = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 10
    assert per_burst < 500, per_burst
