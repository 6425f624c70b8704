"""The real-SocketCAN tests (tests/test_vcan_*.py, tests/test_vm_socketcan.py) inside vcan-vm guests.

For a host whose kernel has no vcan (this project's machines and CI): two guests per session
(tools/vm/suite.py, started in the background right after collection): the bus tests with a virtual
clock, then the systemd tests with systemd as the guest's PID 1. Every in-guest test is reported here as
`test_in_guest[file::name]`: it passes only if it passed in the guest; skipped there is a failure here,
an expected failure (xfail: a known bug, named in its reason) stays one. The paper run's recording is
replayed here, on the host. Where the Debian packages cannot be installed (not root, no registry) all of
it is skipped with that one-line reason. On a host with its own vcan0 (or TORQUECOMP_VCAN set) this
module is skipped: the bus tests run directly there.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tools.vm import harness, rig, suite

_DIRECT, _WHY = suite.host_runs_them_directly()
if _DIRECT:
    pytest.skip(f"no guest needed: {_WHY}", allow_module_level=True)

IN_GUEST = [(job.name, node) for job in suite.JOBS for node in job.test_ids()]
C_TRUE = 0.77  # tests/test_vcan_daemon.py


@pytest.fixture(scope="session")
def guests() -> suite.SuiteResult:
    r = suite.SUITE.result()
    if not r.available:
        pytest.skip(r.reason)
    return r


def _tail(jr: suite.JobResult, n: int = 6000) -> str:
    if jr.vm is None:
        return f"the harness failed: {jr.error}"
    return f"{jr.vm.stderr.strip()}\n--- guest console (tail) ---\n{jr.vm.console[-n:]}"


@pytest.mark.parametrize("job", [j.name for j in suite.JOBS])
def test_guest_ran_every_test_within_its_time_limit(guests: suite.SuiteResult, job: str) -> None:
    jr = guests.jobs[job]
    assert jr.vm is not None, _tail(jr)
    assert jr.vm.completed, f"the guest did not complete: {_tail(jr)}"
    assert jr.outcomes is not None, f"no junit report from the guest: {_tail(jr)}"
    assert sorted(jr.outcomes) == sorted(jr.job.test_ids()), "the guest ran other tests than expected"
    # its duration is reported, not asserted: the hard limit (host wall clock) stopped it if it ran over
    print(f"{job} guest: boot+tests+poweroff {jr.vm.elapsed_s:.0f} s; measurements: {jr.measurements}")


@pytest.mark.parametrize(("job", "node"), IN_GUEST, ids=[node for _, node in IN_GUEST])
def test_in_guest(guests: suite.SuiteResult, job: str, node: str) -> None:
    jr = guests.jobs[job]
    if jr.outcomes is None:
        pytest.fail(f"the guest gave no result for {node}: {_tail(jr, 3000)}")
    got = jr.outcomes.get(node)
    assert got is not None, f"{node} did not run in the guest"
    if got.outcome == "xfailed":
        pytest.xfail(f"in the guest: {got.message}")
    if got.outcome == "skipped":
        pytest.fail(f"skipped inside the guest (which has {harness.ENV_VCAN} set): {got.message}")
    assert got.outcome == "passed", f"{node} {got.outcome} in the guest:\n{got.message}"


def test_guest_recording_replays_on_the_host_to_the_daemons_final_c_hat(guests: suite.SuiteResult) -> None:
    jr = guests.jobs["bus"]
    assert jr.outcomes is not None, _tail(jr, 3000)
    assert (suite.PAPER_ARTIFACTS / "daemon.out").is_file(), f"no paper run in the guest: {_tail(jr, 3000)}"
    got = rig.check_recording_replay(suite.PAPER_ARTIFACTS, C_TRUE)
    print(f"paper run in the guest, replayed on the host: {got}")
