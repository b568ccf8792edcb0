"""What the benchmarks name the machine by: the CPU model, the instruction-set flags that
change which kernels run (AVX2, AVX512-BF16, AMX), the cores, and the thread counts used."""
from __future__ import annotations

import os
import platform
from functools import lru_cache
from pathlib import Path

FLAGS_OF_INTEREST = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")
# "0" or "1" overrides the native-bf16 check (the suite runs both ways; a user can force either)
NATIVE_BF16_ENV = "SGINIT_NATIVE_BF16"


@lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    """The CPU's flags from /proc/cpuinfo (empty where there is none)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


@lru_cache(maxsize=1)
def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def reference_dis_ms(calls: int = 15) -> float:
    """The machine's speed now: the median time of one DIS medium call (one OpenCV thread) on a fixed
    192x640 pair. The same CPU model ran it in 7.3 to 18 ms within one evening (docs/RESULTS.md), so
    a bench JSON carries it beside its figures."""
    import time

    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    a = cv2.GaussianBlur((rng.random((192, 640)) * 255).astype(np.uint8), (7, 7), 2)
    b = np.roll(a, 3, axis=1)
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.calc(a, b, None)
        times = []
        for _ in range(calls):
            t0 = time.perf_counter()
            dis.calc(a, b, None)
            times.append(time.perf_counter() - t0)
    finally:
        cv2.setNumThreads(threads)
    return round(1e3 * float(np.median(times)), 2)


def machine_summary() -> dict:
    """A JSON-ready description for bench output (torch's thread count when torch is loaded), with
    the machine's speed at the time (reference_dis_ms)."""
    import sys

    flags = cpu_flags()
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "flags": {f: f in flags for f in FLAGS_OF_INTEREST},
           "reference_dis_ms": reference_dis_ms()}
    torch = sys.modules.get("torch")
    if torch is not None:
        out["torch_threads"] = torch.get_num_threads()
    return out


def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bf16 in hardware (AVX512-BF16 or AMX), where oneDNN's bf16
    convolutions beat fp32; elsewhere bf16 is emulated and slower. SGINIT_NATIVE_BF16=0/1
    overrides the answer."""
    forced = os.environ.get(NATIVE_BF16_ENV, "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    if forced:
        raise ValueError(f"{NATIVE_BF16_ENV} must be 0 or 1, got {forced!r}")
    import torch

    try:
        onednn_bf16 = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())  # (a private torch call: guarded)
    except (AttributeError, RuntimeError):
        return False
    flags = cpu_flags()
    return onednn_bf16 and ("avx512_bf16" in flags or "amx_bf16" in flags)
