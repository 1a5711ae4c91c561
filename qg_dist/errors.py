"""User-facing errors: one line naming the file and the problem; the CLI turns them into exit code 2."""

from __future__ import annotations

import os


class QGInputError(Exception):
    """Bad input supplied by a user (file, option, value). Printed as one line, exit code 2, no traceback."""

    def __init__(self, path: str | os.PathLike | None, problem: str):
        self.path = None if path is None else os.fspath(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}" if self.path else problem)
