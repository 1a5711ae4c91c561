"""How much memory a Ray worker really holds: private (anonymous) RSS, sampled while work runs.

A worker's ``ru_maxrss`` also counts the pages of Ray's shared-memory object store it has touched (every
partial it put, every argument it read), which are neither its own nor bounded by its tile budget; the
budget is about what the worker allocates. ``private_rss_bytes`` is the anonymous part of the resident set
(``RssAnon`` in /proc/self/status), and ``PeakSampler`` keeps its maximum over a block of work by
sampling every few milliseconds from a daemon thread (the allocations of a numba kernel are seen while it
runs, since the GIL is released).

    with PeakSampler() as s:
        work()
    s.peak   # bytes
"""

from __future__ import annotations

import resource
import threading


def private_rss_bytes() -> int:
    """RssAnon of this process in bytes (Linux), else the peak RSS (ru_maxrss) as an upper bound."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("RssAnon:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return peak_rss_bytes()


def peak_rss_bytes() -> int:
    """This process's peak resident set size so far, shared-memory pages included (ru_maxrss, KiB)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class PeakSampler:
    def __init__(self, interval_s: float = 0.005):
        self.interval = interval_s
        self.peak = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, private_rss_bytes())
            self._stop.wait(self.interval)

    def __enter__(self) -> "PeakSampler":
        self.peak = private_rss_bytes()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, private_rss_bytes())
