"""pytest hooks for the in-guest suite (tools/vm/suite.py); tests/conftest.py imports them.

- after collection: when tests/test_vm_vcan_suite.py is selected and this host has no vcan of its own,
  start the guest in the background at once (TORQUECOMP_VM_BACKGROUND=0: only when first needed);
- at the end: say in one line what became of it (ran, with its time; or skipped, and why);
- on the way out: stop a guest still running.
"""

from __future__ import annotations

import os
from typing import Any

SUITE_FILE = "tests/test_vm_vcan_suite.py"


def pytest_collection_finish(session: Any) -> None:
    if os.environ.get("TORQUECOMP_VM_BACKGROUND", "1") == "0" or session.config.option.collectonly:
        return
    if not any(item.nodeid.startswith(SUITE_FILE) for item in session.items):
        return
    from tools.vm.suite import SUITE, host_runs_them_directly

    if not host_runs_them_directly()[0]:
        SUITE.start()


def pytest_terminal_summary(terminalreporter: Any) -> None:
    from tools.vm.suite import SUITE

    line = SUITE.outcome_line
    if line:
        terminalreporter.write_line(line)


def pytest_unconfigure(config: Any) -> None:
    from tools.vm.suite import SUITE

    SUITE.stop()
