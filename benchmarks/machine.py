"""What a benchmark ran on: shared by the scripts in this folder (they import it by name)."""

from __future__ import annotations

import datetime
import os
import pathlib
import platform


def machine_info() -> dict:
    """CPU model and count, affinity, platform, Python and JAX versions, devices, date."""
    import jax

    model = ""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "processor": platform.processor(),
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }
