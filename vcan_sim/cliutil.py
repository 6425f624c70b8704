"""What the simulator's command lines share: errors as one line with exit status 2."""

from __future__ import annotations

import sys
from typing import NoReturn


def fail(prog: str, message: str, status: int = 2) -> NoReturn:
    """Print `prog: error: message` on one line to stderr and exit with `status`."""
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(status)
