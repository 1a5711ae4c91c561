"""The machine a benchmark ran on, for the header of its results (imported by the bench scripts, which run
with bench/ on sys.path)."""

from __future__ import annotations

import os
import platform


def machine() -> str:
    """'x86_64, 2 cores (CPU model), 24 GiB, Python 3.11.7'."""
    cpu = ""
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    mem = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{platform.machine()}, {os.cpu_count()} cores ({cpu}), {mem:.0f} GiB, Python {platform.python_version()}"


def load() -> str:
    """The load averages over 1, 5 and 15 minutes, '5.1/5.7/5.4' (the machine may be shared)."""
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


def report(text: str, md: str | None) -> None:
    """Print a benchmark's markdown report and append it to ``md`` when given."""
    print(text)
    if md:
        with open(md, "a") as f:
            f.write(text + "\n")
