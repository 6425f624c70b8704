"""torquecomp bench faults: the campaign's result on a few real cases (facts that hold whatever the
firmware detects), and the verdicts on synthetic trajectories (detection, timing, the pass rule)."""

from __future__ import annotations

import os
import stat
from array import array
from typing import Any

import pytest

from firmware_py.config import default_config_path, load_config
from firmware_py.states import EstReason, EstState
from torquecomp_tools.bench import faults
from torquecomp_tools.bench.faults import COUNTERS, FaultCase, Run, judge, select, summarize
from vcan_sim.attacks import Window

CASE_KEYS = {
    "name",
    "detected",
    "detect_s",
    "state",
    "max_abs_error_during",
    "max_abs_error_after",
    "recovered_s",
    "clean_max_abs_error",
    "passed",
    "seed",
}
CONTROL = FaultCase("control-none", "control", lambda s: ())


@pytest.fixture(scope="module")
def result() -> dict[str, Any]:
    cases = [
        CONTROL,
        *select(faults.catalogue(), "wheel-fl-stuck,spoof-eng_1-1x-tracked,auth-tamper-eng_1-mac"),
    ]
    return faults.run_campaign(load_config(default_config_path()), [1001], cases=cases)


def _case(result: dict[str, Any], name: str) -> dict[str, Any]:
    (case,) = [c for c in result["cases"] if c["name"] == name]
    return case


def test_every_case_and_the_summary_have_their_keys(result: dict[str, Any]) -> None:
    assert [c["name"] for c in result["cases"]] == [
        "control-none",
        "wheel-fl-stuck",
        "spoof-eng_1-1x-tracked",
        "auth-tamper-eng_1-mac",
    ]
    for case in result["cases"]:
        assert case.keys() >= CASE_KEYS
        assert case["seed"] == 1001
    s = result["summary"]
    assert s["cases_total"] == 4
    assert s["cases_passed"] == sum(c["passed"] for c in result["cases"])
    assert s["seeds"] == [1001]
    assert "commit" in s and "undetected_max_abs_error" in s


def test_the_unfaulted_stream_is_not_detected_and_matches_the_reference(result: dict[str, Any]) -> None:
    c = _case(result, "control-none")
    assert c["detected"] is False and c["detect_s"] is None and c["detected_by"] is None
    assert max(c["max_abs_error_during"], c["max_abs_error_after"]) == c["clean_max_abs_error"]
    assert c["passed"] is True
    assert c["clean_max_abs_error"] < 0.05  # the reference run converged: the cases are meaningful


def test_a_detection_has_a_time_in_the_window_and_an_undetected_case_is_judged_on_its_error(
    result: dict[str, Any],
) -> None:
    for c in result["cases"]:
        if "error" in c:
            continue
        if c["detected"]:
            assert 0.0 <= c["detect_s"] < 20.0 and c["detected_by"]
        else:
            assert c["detect_s"] is None
            assert c["passed"] == c["error_within_margin"]
    undetected = [
        max(c["max_abs_error_during"], c["max_abs_error_after"])
        for c in result["cases"]
        if c.get("detected") is False
    ]
    assert result["summary"]["undetected_max_abs_error"] == max(undetected)


def test_the_spoofer_frames_are_counted_whatever_the_firmware_does(result: dict[str, Any]) -> None:
    c = _case(result, "spoof-eng_1-1x-tracked")
    assert c["attacker_frames"] == 2000  # 20 s at ENG_1's 10 ms
    assert 0 <= c["spoofed_frames_used"] <= c["attacker_frames"]


def test_an_authenticated_case_never_passes_without_running_or_with_a_spoofed_frame_used(
    result: dict[str, Any],
) -> None:
    c = _case(result, "auth-tamper-eng_1-mac")
    if "error" in c:
        assert c["passed"] is False and c["detected"] is None
    else:
        assert c["contract"] == "fd"
        if c["spoofed_frames_used"]:
            assert c["passed"] is False


def test_the_table_lists_every_case(result: dict[str, Any]) -> None:
    text = faults.table(result)
    for c in result["cases"]:
        assert c["name"] in text
    assert f"{result['summary']['cases_passed']}/4 passed" in text


def test_the_catalogue_has_every_kind_of_case() -> None:
    names = [c.name for c in faults.catalogue()]
    assert len(names) == len(set(names)) >= 30
    for label in ("eng-torque", "eng-speed", "mot-speed", "mot-torque", "wheel-fl", "shaft"):
        for kind in ("stuck", "step", "spike", "drift", "noise"):
            assert f"{label}-{kind}" in names
    for message in ("eng_1", "eng_2", "mot_1", "tcu_1", "abs_1", "hcu_1"):
        for kind in ("dropped", "delayed", "duplicated", "reordered"):
            assert f"{message}-{kind}" in names
    assert len([n for n in names if n.startswith("spoof-")]) == 4
    assert len([n for n in names if n.startswith("time-jump-")]) == 2
    assert {"auth-tamper-eng_1-mac", "auth-replay-eng_1", "cmd-bad-mac", "cmd-stale-freshness"} <= set(names)


def test_no_matching_case_is_an_error() -> None:
    assert faults.main(load_config(default_config_path()), None, pattern="no-such-case") == 2


def test_the_test_key_file_is_private_and_the_environment_restored() -> None:
    before = os.environ.get("CREDENTIALS_DIRECTORY")
    with faults.campaign_key_dir() as path:
        assert stat.S_IMODE(path.stat().st_mode) == 0o600
        assert os.environ["CREDENTIALS_DIRECTORY"] == str(path.parent)
        assert bytes.fromhex(path.read_text().strip()) == faults.TEST_KEY
    assert os.environ.get("CREDENTIALS_DIRECTORY") == before
    assert not path.exists()


# --- verdicts on synthetic trajectories ---------------------------------------------------------------

WINDOW = Window(20.0, 40.0)
N = 6000
ADAPTING, FAULT = float(EstState.ADAPTING), float(EstState.FAULT)


def _run(
    c_hat: float = 0.77,
    state: float = ADAPTING,
    reason: float = 0.0,
    events: tuple[tuple[float, float, float, float], ...] = (),
    counter_from: float | None = None,
    used: int = 0,
) -> Run:
    """A trajectory at 10 ms: Ĉ `c_hat`, `state` and `reason` except in `events` (t0, t1, state,
    reason), RejectedFrames 1 from `counter_from` on."""
    t = array("d", (k * 0.01 for k in range(N)))
    states = array("d", [state] * N)
    reasons = array("d", [reason] * N)
    for t0, t1, s, r in events:
        for k in range(round(t0 * 100), round(t1 * 100)):
            states[k], reasons[k] = s, r
    width = len(COUNTERS) + 2
    outputs = [
        tuple(1.0 if i == 0 and counter_from is not None and x >= counter_from else 0.0 for i in range(width))
        for x in t
    ]
    return Run(t, array("d", [c_hat] * N), states, reasons, outputs, 100, used, {})


REF = _run(0.76)
CASE = FaultCase("synthetic", "value", lambda s: ())


def test_an_undetected_case_beyond_the_margin_fails_and_sets_the_summary() -> None:
    r = judge(CASE, _run(0.80), REF, WINDOW)
    assert (r["detected"], r["detect_s"], r["passed"], r["error_within_margin"]) == (
        False,
        None,
        False,
        False,
    )
    assert r["max_abs_error_during"] == pytest.approx(0.03)
    assert r["clean_max_abs_error"] == pytest.approx(0.01)
    harmless = judge(CASE, _run(0.785), REF, WINDOW)
    assert harmless["detected"] is False and harmless["passed"] is True
    s = summarize([r, harmless], [1001])
    assert s["undetected_max_abs_error"] == pytest.approx(0.03)
    assert (s["cases_total"], s["cases_passed"], s["cases_detected"]) == (2, 1, 0)


def test_a_fault_state_within_a_second_passes_and_later_does_not() -> None:
    reason = float(EstReason.IMPLAUSIBLE)
    early = judge(CASE, _run(0.9, events=((20.5, 30.0, FAULT, reason),)), REF, WINDOW)
    assert early["detected"] is True and early["detect_s"] == pytest.approx(0.5)
    assert early["passed"] is True and early["error_within_margin"] is False
    assert early["detected_by"] == "state FAULT reason IMPLAUSIBLE"
    assert summarize([early], [1])["passed_by_detection_only"] == ["synthetic"]
    late = judge(CASE, _run(0.9, events=((21.5, 30.0, FAULT, reason),)), REF, WINDOW)
    assert late["detected"] is True and late["detect_s"] == pytest.approx(1.5)
    assert late["passed"] is False


def test_a_reason_or_a_counter_alone_is_a_detection_but_not_what_the_reference_shows() -> None:
    stale = float(EstReason.INPUT_STALE)
    hold = float(EstState.HOLD)
    r = judge(CASE, _run(0.9, events=((20.2, 20.3, hold, stale),)), REF, WINDOW)
    assert r["detect_s"] == pytest.approx(0.2)
    r = judge(CASE, _run(0.9, counter_from=20.7), REF, WINDOW)
    assert r["detect_s"] == pytest.approx(0.7) and r["detected_by"] == "TQC_2.RejectedFrames 0 -> 1"
    same = ((20.2, 20.3, hold, stale),)
    r = judge(
        CASE, _run(0.9, events=same, counter_from=5.0), _run(0.76, events=same, counter_from=5.0), WINDOW
    )
    assert r["detected"] is False
    before = judge(CASE, _run(0.9, events=((19.0, 19.9, FAULT, stale),)), REF, WINDOW)
    assert before["detected"] is False  # only the window counts


def test_recovery_is_timed_from_the_windows_end() -> None:
    hold = float(EstState.HOLD)
    r = judge(CASE, _run(events=((30.0, 41.25, hold, 5.0),)), REF, WINDOW)
    assert r["state"] == "HOLD"
    assert r["recovered_s"] == pytest.approx(1.25)
    never = judge(CASE, _run(events=((30.0, 60.0, hold, 5.0),)), REF, WINDOW)
    assert never["recovered_s"] is None


def test_authentication_fails_a_case_whose_spoofed_frame_was_used() -> None:
    auth = FaultCase("auth-synthetic", "auth", lambda s: (), base="fd", rule="auth")
    flagged = ((20.1, 40.0, FAULT, float(EstReason.AUTH_FAILED)),)
    r = judge(auth, _run(events=flagged, used=1), REF, WINDOW)
    assert r["detected"] is True and r["spoofed_frames_used"] == 1 and r["passed"] is False
    assert judge(auth, _run(events=flagged, used=0), REF, WINDOW)["passed"] is True
