"""What this machine is, as far as the model's speed is concerned: CPU model, ISA flags, kernel path.

Speed figures (benchmarks, the precision probe) are only comparable between machines of the same kind, so
every one of them carries these facts. The CPU facts come from ``/proc/cpuinfo`` without importing torch
(``e2e-scale status`` resolves cached probes with them and must stay quick); the torch facts import it.
"""

from __future__ import annotations

import glob
import os
import platform
from functools import lru_cache
from importlib import metadata


@lru_cache(maxsize=1)
def _cpuinfo() -> tuple[str, frozenset[str]]:
    """(model name, flags) of the first CPU in /proc/cpuinfo; the platform's name and no flags elsewhere."""
    model, flags = "", frozenset()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model", "cpu model") and not model:
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = frozenset(value.split())
                if model and flags:
                    break
    except OSError:  # not Linux
        pass
    return model or platform.processor() or platform.machine() or "unknown", flags


def cpu_model() -> str:
    """The CPU's model string, e.g. ``Intel(R) Xeon(R) Processor``."""
    return _cpuinfo()[0]


def cpu_flags() -> dict[str, bool]:
    """The ISA extensions that decide the CPU kernels: AMX tiles (bf16 matrix units), AVX-512 bf16, AVX2."""
    flags = _cpuinfo()[1]
    return {
        "amx": "amx_tile" in flags,
        "amx_bf16": "amx_bf16" in flags,
        "avx512_bf16": "avx512_bf16" in flags,
        "avx512": "avx512f" in flags,
        "avx2": "avx2" in flags,
    }


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask: a SLURM allocation, taskset)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def resolve_threads(threads: int | None, workers: int = 0, per_node: int = 1) -> int:
    """``train.threads``, or the cores this process may use over the node's processes, less the workers."""
    if threads:
        return int(threads)
    return max(1, usable_cores() // max(1, per_node) - int(workers))


def may_have_gpu() -> bool:
    """False only when no GPU device node exists, so torch.cuda cannot be available (no torch import)."""
    return bool(glob.glob("/dev/nvidia[0-9]*") or os.path.exists("/dev/kfd") or platform.system() != "Linux")


def torch_version() -> str:
    try:
        return metadata.version("torch")
    except metadata.PackageNotFoundError:
        return "unknown"


def machine_facts(threads: int | None = None, device: str = "cpu") -> dict:
    """CPU model, torch's CPU kernel level (``torch.backends.cpu.get_cpu_capability()``), AMX yes/no,
    threads, and the GPU's name on CUDA: printed by every benchmark, recorded with every probe."""
    import torch

    facts = {
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        **cpu_flags(),
        "threads": int(threads if threads is not None else torch.get_num_threads()),
        "cores": usable_cores(),
        "torch": torch.__version__,
        "device": str(device),
    }
    if isa := onednn_isa_cap():
        facts["onednn_max_isa"] = isa
    if str(device).startswith("cuda") and torch.cuda.is_available():
        dev = torch.device(device)
        facts["gpu"] = torch.cuda.get_device_name(dev)
        facts["gpu_bf16"] = bool(torch.cuda.is_bf16_supported())
    return facts


def onednn_isa_cap() -> str | None:
    """``ONEDNN_MAX_CPU_ISA`` (or its old name): the ISA oneDNN's kernels are capped at, e.g. AVX512_CORE,
    which runs an AMX CPU's convolutions as one without AMX would; None when not set."""
    return os.environ.get("ONEDNN_MAX_CPU_ISA") or os.environ.get("DNNL_MAX_CPU_ISA") or None


def facts_line(facts: dict) -> str:
    """One line for a benchmark's header, e.g. ``CPU Intel(R) Xeon(R) Processor, kernels AVX512, AMX yes``."""
    amx = "yes" if facts["amx"] else "no"
    line = (
        f"CPU {facts['cpu_model']}, kernels {facts['cpu_capability']}, AMX {amx}, "
        f"AVX-512 bf16 {'yes' if facts['avx512_bf16'] else 'no'}, {facts['threads']} thread(s) of "
        f"{facts['cores']} core(s), torch {facts['torch']}, device {facts['device']}"
    )
    if "onednn_max_isa" in facts:
        line += f", oneDNN capped at {facts['onednn_max_isa']}"
    if "gpu" in facts:
        line += f" ({facts['gpu']}, bf16 {'yes' if facts['gpu_bf16'] else 'no'})"
    return line
