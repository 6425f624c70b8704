"""Run a test in a pytest process of its own, where no other thread of the suite allocates.

tracemalloc and the garbage collector's callbacks see the whole process: while `make test` runs,
the QEMU suite's background thread (tools/vm/pytest_plugin.py) reads the guests' consoles and
allocates at any moment, which an allocation test would count as the loop's. `@in_own_process`
reruns the decorated test, by its node id, in a fresh pytest process with that thread off, and
passes or fails with it. The test's fixtures are still set up in the parent (unused there).
"""

from __future__ import annotations

import functools
import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
_CHILD = "TORQUECOMP_TEST_ISOLATED"


def in_own_process(test: Callable[..., None]) -> Callable[..., None]:
    """The decorated test runs only in a child pytest process; the parent checks its outcome."""

    @functools.wraps(test)
    def wrapper(*args: Any, **kwargs: Any) -> None:
        if os.environ.get(_CHILD) == "1":
            test(*args, **kwargs)
            return
        node_id = os.environ["PYTEST_CURRENT_TEST"].rsplit(" ", 1)[0]  # "file::name[param] (call)"
        env = {**os.environ, _CHILD: "1", "TORQUECOMP_VM_BACKGROUND": "0"}
        proc = subprocess.run(
            [sys.executable, "-m", "pytest", "-o", "addopts=", "-q", "-p", "no:cacheprovider", node_id],
            cwd=ROOT, env=env, capture_output=True, text=True,
        )  # fmt: skip
        assert proc.returncode == 0, (
            f"{node_id} in its own process:\n{proc.stdout[-4000:]}{proc.stderr[-2000:]}"
        )
        assert re.search(r"^1 passed in ", proc.stdout, re.M), proc.stdout[-2000:]  # ran, not skipped

    return wrapper
