"""Fault injection for the failure tests, through a documented environment hook (no test code in the
constructors).

``QG_FAULT_CRASH_ONCE=PATH``: the tile actor owning tile 0 kills its own process inside its first render
of tile 0 when PATH does not exist, after creating PATH (a crash mid-render); the restarted actor finds
PATH and carries on. The Ray executor forwards the variable to the actors it starts (``runtime_env``), so
a test sets it around one job (tests/test_distributed.py).
"""

from __future__ import annotations

import os

CRASH_ONCE = "QG_FAULT_CRASH_ONCE"


def actor_env() -> dict[str, str]:
    """The fault variables of this process, for the actors' runtime_env (empty: none set)."""
    return {CRASH_ONCE: os.environ[CRASH_ONCE]} if CRASH_ONCE in os.environ else {}


def crash_once_if_asked(tile_id: int) -> None:
    path = os.environ.get(CRASH_ONCE)
    if path and tile_id == 0 and not os.path.exists(path):
        open(path, "w").close()
        os._exit(1)
