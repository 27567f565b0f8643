"""The machine a measurement ran on, recorded beside what it measured.

Two hosts of the same kind can differ in their CPU and in the vector instructions torch dispatches to. Wall
times then differ by factors, and a network retrained with the same seed and data can come out with other
weights (floating-point sums taken in another order), so a record that names its host explains a changed
fingerprint or a faster run.
"""

from __future__ import annotations

import os
import platform


def host() -> dict:
    """The CPU model, its core count and the torch build's vector instructions on this machine."""
    import torch

    return {
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),  # e.g. AVX2, AVX512
    }


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
