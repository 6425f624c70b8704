"""The learned state at the daemon's side: restored at the start, saved on a thread of its own.

`persistence` is the file format; here is when it is read and written. The loop hands a
snapshot to `StateSaver.submit` and goes on, so that fsync never delays a step; the last
snapshot is written synchronously at the stop. A state file that is refused at the start is
kept aside (`NAME.rejected`) rather than overwritten by the first save.
"""

from __future__ import annotations

import logging
import os
import threading
from pathlib import Path

from .estimator import Estimator
from .persistence import load_state, save_state
from .realtime import leave_realtime

log = logging.getLogger("torquecomp")

#: A refused state file is kept beside the new one under its name with this suffix.
REJECTED_SUFFIX = ".rejected"
#: How long the stop waits for a save in progress, s.
SAVER_JOIN_TIMEOUT_S = 5.0


def restore_state(estimator: Estimator, path: Path) -> None:
    """Load the state saved at `path` into `estimator`, or keep its C^0 with a logged reason."""
    params = estimator.params
    state, why = load_state(path, estimator.law.name, params.c_min, params.c_max)
    if state is None:
        log.warning("%s; starting from the configured C^0 = %.4f", why, params.c0)
        keep_rejected(path)
        return
    try:
        estimator.import_state(state.values)
    except ValueError as exc:
        estimator.reset(params.c0)
        log.warning("%s: saved state refused (%s); starting from C^0 = %.4f", path, exc, params.c0)
        keep_rejected(path)
        return
    log.info("restored C^ = %.4f from %s", estimator.c_hat, path)


def keep_rejected(path: Path) -> None:
    """Move a state file that was refused to `NAME.rejected` (replacing an older one), so that the
    first save does not destroy what may be a learned Ĉ of another law or version."""
    if not os.path.lexists(path):
        return
    aside = path.with_name(path.name + REJECTED_SUFFIX)
    try:
        os.replace(path, aside)
    except OSError as exc:
        log.warning("cannot keep the refused %s as %s (%s): the next save replaces it", path, aside, exc)
        return
    log.warning("the refused state is kept as %s", aside)


class StateSaver:
    """Writes the learned state on its own thread; the loop only hands over a snapshot.

    A snapshot submitted while the previous one is still being written replaces any other
    waiting one: only the newest is written.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._pending: tuple[str, list[float]] | None = None
        self._cond = threading.Condition()
        self._stop = False
        self.saves = 0
        self.failures = 0
        self._thread = threading.Thread(target=self._run, name="torquecomp-saver", daemon=True)
        self._thread.start()

    def submit(self, law: str, values: list[float]) -> None:
        """Hand over a snapshot (the law's name and its exported state) to be written soon."""
        with self._cond:
            self._pending = (law, values)
            self._cond.notify()

    def _run(self) -> None:
        leave_realtime()  # started from the loop's thread on a reload: fsync must not outrank the loop
        while True:
            with self._cond:
                while self._pending is None and not self._stop:
                    self._cond.wait()
                job, self._pending = self._pending, None
                stop = self._stop
            if job is not None:
                self._write(*job)
            if stop and job is None:
                return

    def _write(self, law: str, values: list[float]) -> bool:
        try:
            save_state(self.path, law, values)
            self.saves += 1
        except OSError as exc:
            self.failures += 1
            log.error("saving state to %s failed: %s", self.path, exc)
            return False
        return True

    def close(self, law: str, values: list[float]) -> bool:
        """Save a last snapshot synchronously and stop the thread; False (logged) if that save failed."""
        with self._cond:
            self._stop = True
            self._pending = None
            self._cond.notify()
        self._thread.join(timeout=SAVER_JOIN_TIMEOUT_S)
        return self._write(law, values)
