"""The guarded estimate and the trust boundary end to end (docs/trust.md): a forgery that passes
every check moves a converged Ĉ no faster than the slew limit; a distrusted message puts the state
in FAULT with its own reason; authenticated commands act, are acknowledged, and are refused
when forged or stale."""

from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path

import pytest

from firmware_py.config import Config, load_config
from firmware_py.loop import NullSink, replay_frames
from firmware_py.replay import RecordingLoop
from firmware_py.states import CmdAck, EstReason, EstState, TrustFault
from firmware_py.wiring import build_compensator
from tests.conftest import ROOT
from torquecomp_tools.bench.cases import Case, SimRun, simulate
from vcan_sim.attacks import Command, Contract

C_TRUE = 0.77


@pytest.fixture(scope="module")
def paper_run() -> SimRun:
    return simulate(Case("paper", C_TRUE, 1.0, seed=3), ideal=False)  # a tuning seed


def _replay(config: Config, frames, state: list[float] | None = None) -> RecordingLoop:
    comp = build_compensator(config, NullSink(), loop_class=RecordingLoop)
    if state is not None:
        comp.estimator.import_state(state)
    loop = comp.loop
    assert isinstance(loop, RecordingLoop)
    loop.attach_recorder()
    replay_frames(loop, frames)
    return loop


def _with_guards(config: Config, slew: float, sigma: float, residual: float = 0.0) -> Config:
    """The slew limit, the outlier test's σ and the stretch residual limit (0: off) replaced."""
    laws = dict(config.law_params)
    laws["filtered_rls"] = dataclasses.replace(
        laws["filtered_rls"], outlier_sigma=sigma, stretch_residual_limit=residual
    )
    return dataclasses.replace(
        config, estimator=dataclasses.replace(config.estimator, slew_rate_per_s=slew), law_params=laws
    )


def test_a_consistent_forgery_moves_a_converged_c_hat_no_faster_than_the_slew_limit(
    shipped_config: Config, paper_run: SimRun
) -> None:
    """T'_e_net reported 1.5 times too high, with valid checksums and counters: exactly what C
    falling to C/1.5 looks like, so no check can see it. A gateway that has converged on C (a
    restored state, σ(Ĉ) well below `converged_uncertainty`) sees 10 s of it from 20 s: the
    transmitted Ĉ moves by at most 0.001/s × 10 s; without the guards by far more."""
    learned = [C_TRUE, 0.0, 1000.0, 0.0, 100.0, 1.0, 40.0]  # 1000 s of reference data
    t_start = paper_run.frames[0][0]
    t0, t1 = t_start + 20.0, t_start + 30.0
    eng_1 = Contract.load()["ENG_1"]
    forged = []
    for t_s, can_id, data in paper_run.frames:
        if can_id == eng_1.frame_id and t0 <= t_s < t1:
            torque = eng_1.value(data, "EngTrqNetNom")
            data = eng_1.with_checksum(eng_1.with_value(data, "EngTrqNetNom", 1.5 * torque))
        forged.append((t_s, can_id, data))
    restored = build_compensator(shipped_config, NullSink()).estimator
    restored.import_state(learned)
    assert restored.law.converged  # and so the slew limit holds from the first step
    moves = {}
    for name, config in (
        ("guarded", shipped_config),
        ("unguarded", _with_guards(shipped_config, 0.0, 0.0)),
    ):
        loop = _replay(config, forged, learned)
        c = loop.columns["c_hat"]
        ts = loop.columns["t_s"]
        k0 = next(k for k, t in enumerate(ts) if t >= t0)
        window = [abs(c[k] - c[k0]) for k in range(k0, len(c)) if ts[k] < t1]
        moves[name] = max(window)
        adapting = [loop.columns["state"][k] for k in range(k0, len(c)) if ts[k] < t1]
        assert EstState.CONVERGED in adapting or EstState.ADAPTING in adapting  # the forgery was used
    assert moves["guarded"] <= 0.001 * 10.0 + 1e-9
    assert moves["unguarded"] > 0.02  # the forgery works on the law alone


def test_a_second_sender_puts_the_state_in_fault_with_its_own_reason(
    shipped_config: Config, paper_run: SimRun
) -> None:
    """The issue's attack (counter + 1, the real rate, torque ×2) from 20 s: FAULT with
    INPUT_CONFLICT within a few frames, counted once on TQC_3, Ĉ held."""
    eng_1 = Contract.load()["ENG_1"]
    frames = []
    for t_s, can_id, data in paper_run.frames:
        frames.append((t_s, can_id, data))
        if can_id == eng_1.frame_id and 20.0 <= t_s - paper_run.frames[0][0] < 25.0:
            fake = eng_1.with_value(data, "EngTrqNetNom", 2.0 * eng_1.value(data, "EngTrqNetNom"))
            fake = eng_1.with_checksum(eng_1.with_counter(fake, eng_1.next_counter(eng_1.counter(data))))
            frames.append((t_s + 0.0005, can_id, fake))
    loop = _replay(shipped_config, frames)
    t0 = paper_run.frames[0][0]
    ts = [t - t0 for t in loop.columns["t_s"]]
    first = next(k for k, t in enumerate(ts) if t >= 20.0)
    fault = next(k for k in range(first, len(ts)) if loop.columns["reason"][k] == EstReason.INPUT_CONFLICT)
    assert ts[fault] - 20.0 < 0.1 and loop.columns["state"][fault] == EstState.FAULT
    held = [loop.columns["c_hat"][k] for k in range(fault, len(ts)) if ts[k] < 25.0]
    assert max(held) == min(held)
    assert loop.codec.monitor.conflict_events == 1 and loop.codec.monitor.last_message == "ENG_1"


# --- the authenticated contract ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def fd(tmp_path_factory: pytest.TempPathFactory) -> tuple[Config, bytes, list[tuple[float, int, bytes]]]:
    """The FD contract's configuration with a key file, and a signed paper run (seed 3)."""
    import subprocess

    d = tmp_path_factory.mktemp("fd")
    key = bytes(range(16))
    key_file = d / "secoc.key"
    key_file.write_text(key.hex() + "\n")
    os.chmod(key_file, 0o600)
    text = (ROOT / "dbc/torquecomp_fd.toml").read_text()
    text = text.replace('dbc = "torquecomp_p2_fd.dbc"', f'dbc = "{ROOT / "dbc/torquecomp_p2_fd.dbc"}"')
    text = text.replace('key_file = ""', f'key_file = "{key_file}"')
    toml = d / "fd.toml"
    toml.write_text(text)
    log = d / "fd.log"
    subprocess.run(
        [sys.executable, "-m", "vcan_sim", "--scenario", "paper", "--c-true", str(C_TRUE), "--seed", "3",
         "--duration", "30", "--dbc", str(ROOT / "dbc/torquecomp_p2_fd.dbc"), "--key", str(key_file),
         "--log", str(log)],
        check=True, capture_output=True,
    )  # fmt: skip
    from firmware_py.logs import LogStats, read_frames

    frames = [(f[0], f[1], f[2]) for f in read_frames(log, LogStats())]
    return load_config(toml), key, frames


def _commands(frames, coder, key: bytes, plan: list[tuple[float, int, float, int]]):
    """`frames` with TQC_CMD frames (time from the start s, command, value, freshness) merged in."""
    t0 = frames[0][0]
    extra = []
    for i, (at_s, command, value, freshness) in enumerate(plan):
        payload = Command(coder, 0.0, command, value, key, freshness, counter=i % 16).payload()
        extra.append((t0 + at_s, coder.frame_id, payload))
    return sorted(frames + extra, key=lambda f: f[0])


def test_authenticated_commands_act_and_are_acknowledged(fd) -> None:
    config, key, frames = fd
    coder = Contract.load(Path(config.contract.dbc))["TQC_CMD"]
    plan = [  # (the paper scenario adapts from 4.8 s to 15.5 s and from 23.8 s on)
        (6.0, 2, 0.0, 100),  # FREEZE
        (10.0, 3, 0.0, 101),  # UNFREEZE
        (20.0, 1, 1.2, 102),  # SET_C_HAT 1.2
        (21.0, 1, 1.3, 102),  # the same freshness again: a replay
        (23.5, 1, 2.0, 103),  # outside [c_min, c_max] (after the 2 s of distrust the replay began)
    ]
    loop = _replay(config, _commands(frames, coder, key, plan))
    t0 = frames[0][0]
    ts = [t - t0 for t in loop.columns["t_s"]]
    c = loop.columns["c_hat"]
    state = loop.columns["state"]

    def at(t_s: float) -> int:
        return next(k for k, t in enumerate(ts) if t >= t_s)

    frozen = list(range(at(6.05), at(10.0)))
    assert all(state[k] == EstState.HOLD for k in frozen) and len({c[k] for k in frozen}) == 1
    assert all(loop.columns["reason"][k] == EstReason.NONE for k in frozen)
    assert any(state[k] in (EstState.ADAPTING, EstState.CONVERGED) for k in range(at(10.05), at(15.0)))
    assert c[at(20.02)] == 1.2 and c[at(21.5)] == 1.2
    assert loop.cmd_events == 5 and loop.cmd_ack == CmdAck.REFUSED_VALUE
    assert loop.codec.command_rx is not None and loop.codec.command_rx.accepted == 4  # the replay refused


def test_forged_and_stale_commands_are_refused(fd) -> None:
    config, key, frames = fd
    coder = Contract.load(Path(config.contract.dbc))["TQC_CMD"]
    forged = _commands(frames, coder, bytes(16), [(15.0, 1, 1.2, 500)])  # the wrong key
    loop = _replay(config, forged)
    assert loop.cmd_ack == CmdAck.REFUSED_AUTH and loop.cmd_events == 1
    assert abs(loop.estimator.c_hat - 1.2) > 0.1
    assert loop.codec.monitor.auth_failures == 1  # counted (TQC_3.AuthFailures)
    stale = _commands(frames, coder, key, [(10.0, 2, 0.0, 7), (15.0, 3, 0.0, 7)])
    loop = _replay(config, stale)
    assert loop.cmd_ack == CmdAck.REFUSED_STALE and loop.estimator.frozen


def test_a_forged_input_frame_on_the_authenticated_contract_is_never_used(fd) -> None:
    config, _key, frames = fd
    eng_1 = Contract.load(Path(config.contract.dbc))["ENG_1"]
    t0 = frames[0][0]
    out = []
    for t_s, can_id, data in frames:
        if can_id == eng_1.frame_id and 10.0 <= t_s - t0 < 12.0:
            data = eng_1.with_checksum(
                eng_1.with_value(data, "EngTrqNetNom", 2.0 * eng_1.value(data, "EngTrqNetNom") + 1)
            )
        out.append((t_s, can_id, data))
    loop = _replay(config, out)
    rx = next(r for r in loop.codec.rx.values() if r.name == "ENG_1")
    assert rx.rejected[1] == 200  # every one of the 200 tampered frames refused for its MAC ("auth")
    reasons = set(
        loop.columns["reason"][k] for k, t in enumerate(loop.columns["t_s"]) if 10.05 <= t - t0 < 12.0
    )
    assert reasons == {EstReason.AUTH_FAILED}


def test_time_going_back_is_counted_and_restarts_the_inputs_and_the_stretch(
    shipped_config: Config, paper_run: SimRun
) -> None:
    """The issue's log whose time goes back 1 s at 30 s (in an adaptation stretch): counted once,
    every message stale until its next frame, the stretch ended; before, Ĉ moved by 0.05 within
    1 s on such a log."""
    t_start = paper_run.frames[0][0]
    jumped = [(t - 1.0 if t - t_start >= 30.0 else t, i, d) for t, i, d in paper_run.frames]
    loop = _replay(shipped_config, jumped)
    clean = _replay(shipped_config, paper_run.frames)
    assert loop.time_jumps == 1 and clean.time_jumps == 0
    assert loop.trust_fault == TrustFault.TIME_BACKWARDS
    k = next(
        k
        for k, t in enumerate(loop.columns["t_s"])
        if t - t_start >= 30.0 - 1.0 and k > 100 and loop.columns["t_s"][k] < loop.columns["t_s"][k - 1]
    )
    # right after the jump: stale inputs (FAULT), then the enable logic's lock time again
    after = [EstReason(int(r)) for r in loop.columns["reason"][k : k + 60]]
    assert after[0] is EstReason.CLUTCH_SETTLING  # the enable logic's lock time starts again
    held = loop.columns["c_hat"][k - 1 : k + 60]
    assert max(held) - min(held) < 1e-12  # nothing learned across the jump


def test_the_outlier_test_finds_a_frozen_motor_torque(shipped_config: Config, paper_run: SimRun) -> None:
    """MOT_1.MotTrq frozen from 25 s with a running counter: no plausibility check can tell a
    held torque from a real one, the law's residuals can: samples refused, the stretch dropped,
    DEGRADED with OUTLIER within 2 s; without the test, no refusal at all. (Before the first
    convergence that is detection, not a bound: a later stretch the fault fits as well as a
    different C still moves Ĉ, docs/trust.md.)"""
    mot_1 = Contract.load()["MOT_1"]
    t_start = paper_run.frames[0][0]
    frozen: list[tuple[float, int, bytes]] = []
    held = None
    for t_s, can_id, data in paper_run.frames:
        if can_id == mot_1.frame_id and t_s - t_start >= 25.0:
            if held is None:
                held = mot_1.value(data, "MotTrq")
            data = mot_1.with_checksum(mot_1.with_value(data, "MotTrq", held))
        frozen.append((t_s, can_id, data))
    guarded = _replay(shipped_config, frozen)
    bare = _replay(_with_guards(shipped_config, 0.001, 0.0), frozen)
    first = next(
        t - t_start
        for t, r in zip(guarded.columns["t_s"], guarded.columns["reason"], strict=True)
        if r == EstReason.OUTLIER
    )
    assert 25.0 <= first < 27.0 and guarded.estimator.law.outlier_events >= 1
    assert bare.estimator.law.outlier_refusals == 0 and EstReason.OUTLIER not in set(bare.columns["reason"])


class _ResidualLoop(RecordingLoop):
    """Also records the law's residual power after every step."""

    def attach_recorder(self) -> None:
        super().attach_recorder()
        self.residual: list[float] = []

    def step(self, t_s: float) -> None:
        super().step(t_s)
        self.residual.append(self.estimator.law.residual)


def _drifting_wheel(run: SimRun, from_s: float, km_h_per_s: float) -> list[tuple[float, int, bytes]]:
    """ABS_1.WhlSpdFL drifting away from `from_s` on, checksums and counters valid."""
    abs_1 = Contract.load()["ABS_1"]
    t_start = run.frames[0][0]
    out = []
    for t_s, can_id, data in run.frames:
        if can_id == abs_1.frame_id and t_s - t_start >= from_s:
            v = abs_1.value(data, "WhlSpdFL") + km_h_per_s * (t_s - t_start - from_s)
            data = abs_1.with_checksum(abs_1.with_value(data, "WhlSpdFL", v))
        out.append((t_s, can_id, data))
    return out


def test_the_stretch_residual_test_drops_a_stretch_the_model_does_not_fit(
    shipped_config: Config, paper_run: SimRun
) -> None:
    """One driven wheel drifting by 0.1 km/h/s from 20 s: within every plausibility tolerance for
    12 s, an acceleration bias the law would fit with a wrong C, and a residual far above the
    sensor noise. With the stretch residual test alone (outlier test off), the next stretch is
    dropped within a second of its first update (DEGRADED, OUTLIER) and Ĉ stays within 0.02 of
    where the fault found it; without it, no OUTLIER and Ĉ pulled more than 0.03 away."""
    frames = _drifting_wheel(paper_run, 20.0, 0.1)
    t_start = paper_run.frames[0][0]
    result = {}
    for name, residual in (("tested", 8.0), ("untested", 0.0)):
        loop = _replay(_with_guards(shipped_config, 0.001, 0.0, residual), frames)
        ts = [t - t_start for t in loop.columns["t_s"]]
        c = loop.columns["c_hat"]
        reasons = loop.columns["reason"]
        k0 = next(k for k, t in enumerate(ts) if t >= 20.0)
        state = loop.columns["state"]
        first_update = next(ts[k] for k in range(k0, len(ts)) if state[k] == EstState.ADAPTING)
        first_drop = next((ts[k] for k in range(k0, len(ts)) if reasons[k] == EstReason.OUTLIER), None)
        move = max(abs(c[k] - c[k0]) for k in range(k0, len(ts)) if ts[k] < 35.0)
        result[name] = (first_update, first_drop, move)
    first_update, first_drop, move = result["tested"]
    assert first_drop is not None and first_update < first_drop < first_update + 1.0
    assert move < 0.02
    assert result["untested"][1] is None and result["untested"][2] > 0.03


def test_a_dropped_stretch_leaves_the_residual_power_as_it_found_it(
    shipped_config: Config, paper_run: SimRun
) -> None:
    """The residual power is what the outlier test's threshold scales with: if a faulty stretch's
    samples stayed in it after the stretch was dropped, each dropped stretch would loosen the test
    for the next (a frozen motor torque got through on the fourth try that way)."""
    comp = build_compensator(
        _with_guards(shipped_config, 0.001, 5.0, 8.0), NullSink(), loop_class=_ResidualLoop
    )
    loop = comp.loop
    assert isinstance(loop, _ResidualLoop)
    loop.attach_recorder()
    replay_frames(loop, _drifting_wheel(paper_run, 20.0, 0.1))
    state = loop.columns["state"]
    reason = loop.columns["reason"]
    drops = [k for k in range(1, len(reason)) if reason[k] == EstReason.OUTLIER != reason[k - 1]]
    assert len(drops) >= 2
    for k in drops:
        adapting = EstState.ADAPTING
        start = max(j for j in range(k) if state[j] != adapting and state[j + 1] == adapting)
        assert loop.residual[start] != loop.residual[k - 1]  # the stretch did move it ...
        assert loop.residual[k] == loop.residual[start]  # ... and the drop put it back
