"""What a run's numbers depend on besides its config: the CPU, its vector capability, and the
torch and BLAS builds. The same seed and config give the same numbers only where these match
(a run rerun on another CPU diverges once the first updates round differently), so every
run's ``config.json`` records them under ``machine``."""

from __future__ import annotations

import json
import os
import platform
import sys
from pathlib import Path

import torch


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def blas_build() -> str:
    """The BLAS torch was built with, as its build summary names it (MKL's version line, else
    the ``BLAS_INFO`` setting)."""
    summary = torch.__config__.show()
    for line in summary.splitlines():
        if "Math Kernel Library" in line or "OpenBLAS" in line:
            return line.strip(" -")
    for setting in summary.replace(",", "\n").splitlines():
        if "BLAS_INFO=" in setting:
            return setting.strip().removeprefix("BLAS_INFO=")
    return "unknown"


def machine_facts() -> dict[str, object]:
    facts: dict[str, object] = {
        "cpu_model": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "blas": blas_build(),
        "python": platform.python_version(),
        "platform": f"{sys.platform}-{platform.machine()}",
    }
    if torch.cuda.is_available():
        facts["gpu"] = torch.cuda.get_device_name()
    return facts


def machine_description() -> str:
    """CPU model and core count (and the GPU, if torch sees one), for reports."""
    facts = machine_facts()
    text = f"{facts['cpu_model']}, {facts['cores']} cores, torch {facts['torch']}"
    return text + (f", GPU {facts['gpu']}" if "gpu" in facts else "")


def differences(recorded: dict, current: dict) -> list[str]:
    """The facts that bit-identical numbers need and that differ, as 'key: recorded -> now'."""
    keys = ("cpu_model", "cpu_capability", "torch", "blas")
    return [f"{k}: {recorded.get(k)} -> {current.get(k)}" for k in keys
            if recorded.get(k) != current.get(k)]  # fmt: skip


def machine_change(run_dir: Path) -> str | None:
    """What differs between the machine recorded in ``run_dir/config.json`` and this one, as a
    warning; None where nothing does (or a run folder from before machines were recorded)."""
    recorded = json.loads((run_dir / "config.json").read_text()).get("machine")
    moved = differences(recorded, machine_facts()) if isinstance(recorded, dict) else []
    if not moved:
        return None
    return (f"{run_dir} was started on another machine ({'; '.join(moved)}): the resumed run "
            "will not match one run there without a stop")  # fmt: skip
