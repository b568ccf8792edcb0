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


def machine_summary() -> dict:
    """A JSON-ready description for bench output (torch's thread count when torch is loaded)."""
    import sys

    flags = cpu_flags()
    out = {"cpu": cpu_model(), "cores": os.cpu_count(), "flags": {f: f in flags for f in FLAGS_OF_INTEREST}}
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
