"""What machine a run's numbers come from: the device's name, the CPU's ISA flags and the kernels
and BLAS / oneDNN builds torch uses (recorded in every run, and beside every benchmark row)."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

import torch

# CPU features that change which kernels torch runs, and so a run's numbers in their last bits.
ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "avx512_vnni", "avx512_fp16", "amx_tile", "amx_bf16")


def machine(device: str | torch.device = "cpu") -> dict[str, Any]:
    """What a run's numbers depend on beyond its code: the device, the CPU's ISA flags, the
    kernels torch picks for it, and the BLAS / oneDNN builds (from torch's build config)."""
    try:
        flags = set(next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                         if line.startswith("flags")).split(":", 1)[1].split())
    except (OSError, StopIteration):
        flags = set()
    config = torch.__config__.show()
    def built_with(marker: str) -> str:
        return next((line.strip(" -") for line in config.splitlines() if marker in line), "")
    info = {"device": device_name(device), "cpu": device_name("cpu"), "cpu_isa_flags": [f for f in ISA_FLAGS if f in flags],
            "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "mkl": built_with("Math Kernel Library"), "onednn": built_with("MKL-DNN")}
    if torch.device(device).type == "cuda":
        info |= {"cuda": torch.version.cuda, "cudnn": str(torch.backends.cudnn.version())}
    return info


def device_name(device: str | torch.device = "cpu") -> str:
    """A human-readable name of the compute device, e.g. the CPU model or the GPU's name."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return f"{platform.processor() or 'cpu'} ({os.cpu_count()} cores)"
