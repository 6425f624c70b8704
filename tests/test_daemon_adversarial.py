"""An adversarial operator: bad values, special files in place of the configuration or the state,
a refused state kept aside, a reload that moves the state. Each case fails without its fix."""

from __future__ import annotations

import logging
import os
import resource
import subprocess
import sys
import threading

import can
import pytest

from firmware_py import persistence, statesaver
from firmware_py.buslink import BusLink
from firmware_py.config import load_config, replace_bus
from firmware_py.errors import ConfigError
from firmware_py.loop import NullSink
from firmware_py.persistence import encode_state, load_state, save_state
from firmware_py.wiring import build_compensator
from tests.conftest import ROOT
from tests.fakeclock import THREAD_DEADLINE_S
from tests.test_daemon import FlakyBus, daemon_config, fake_daemon, run, steps_s


def _in_thread(target, timeout_s: float = 5.0) -> list[object]:
    """Run `target` on a scratch thread; its result (or exception) in a list, empty if it hung."""
    out: list[object] = []

    def run() -> None:
        try:
            out.append(target())
        except Exception as exc:  # handed to the test, which checks it
            out.append(exc)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    return out


# -- configuration ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        # inf: the periodic save never comes, a kill loses everything learned since the start
        ("interval_s = 10.0", "interval_s = inf", "persistence.interval_s"),
        # 1e-300 s asked for a save (an fsync) at every step
        ("interval_s = 10.0", "interval_s = 1e-300", "persistence.interval_s"),
        # beyond a million frames the "bounded" queue is no bound
        ("rx_queue_frames = 4096", "rx_queue_frames = 100000000000000000", "bus.rx_queue_frames"),
        # inf went into the generated timeout check as the name `inf`: NameError at the first step
        ("timeout_multiple = 10.0", "timeout_multiple = inf", "contract.timeout_multiple"),
        (
            "# [contract.messages.ENG_2]",
            "[contract.messages.ENG_2]\ntimeout_multiple = inf",
            "contract.messages.ENG_2.timeout_multiple",
        ),
        # below one cycle the message is timed out between any two frames
        (
            "# [contract.messages.ENG_2]",
            "[contract.messages.ENG_2]\ntimeout_multiple = 0.5",
            "contract.messages.ENG_2.timeout_multiple",
        ),
        (
            "# [contract.messages.ENG_2]",
            "[contract.messages.ENG_2]\ncycle_time_s = inf",
            "contract.messages.ENG_2.cycle_time_s",
        ),
        # a NUL was a ValueError traceback at the first read of the state
        ('path = "/var/lib/torquecomp/state.bin"', 'path = "/var/lib/st\\u0000ate.bin"', "persistence.path"),
        # "/" names no file: a traceback in the saver
        ('path = "/var/lib/torquecomp/state.bin"', 'path = "/"', "persistence.path"),
    ],
    ids=[
        "interval-inf",
        "interval-tiny",
        "queue-huge",
        "timeout-inf",
        "message-timeout-inf",
        "message-timeout-half",
        "cycle-inf",
        "nul",
        "root",
    ],
)
def test_meaningless_values_are_refused(tmp_path, old: str, new: str, key: str) -> None:
    path = daemon_config(tmp_path, "unused")
    text = path.read_text(encoding="utf-8")
    old = old if old in text else old.replace("/var/lib/torquecomp/state.bin", str(tmp_path / "state.bin"))
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.key == key


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_configuration_that_is_not_a_regular_file_is_refused_at_once(tmp_path, kind: str) -> None:
    path = tmp_path / "cfg.toml"
    if kind == "fifo":
        os.mkfifo(path)  # opening it for reading used to block until a writer came: a hung reload
    else:
        path.symlink_to("/dev/null")
    out = _in_thread(lambda: load_config(path))
    assert out, "load_config hung"
    assert isinstance(out[0], ConfigError) and "not a regular file" in out[0].found, out


def test_reload_with_a_non_finite_timeout_keeps_the_daemon_running(tmp_path, caplog) -> None:
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-adv-inf")
    good = path.read_text(encoding="utf-8")
    config = load_config(path)

    def on_step(comp, _t_s: float) -> None:
        if comp.loop.steps == 20:
            path.write_text(
                good.replace("# [contract.messages.ENG_2]", "[contract.messages.ENG_2]\ncycle_time_s = inf"),
                encoding="utf-8",
            )
            daemon.reload_requested.set()  # handled after this step

    daemon, _ = fake_daemon(config, config_path=path, bus=FlakyBus(), on_step=on_step)
    caplog.set_level("INFO", logger="torquecomp")
    assert run(daemon, steps_s(100)) == 0
    assert daemon.comp.loop.steps == 100 and daemon.config is config  # ran on, unchanged
    assert "reload refused" in caplog.text and "cycle_time_s" in caplog.text


# -- the state file -----------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_state_that_is_not_a_regular_file_is_refused_at_once(tmp_path, kind: str) -> None:
    path = tmp_path / "state.bin"
    if kind == "fifo":
        os.mkfifo(path)  # used to block the start for good (SIGTERM did not end it)
    else:
        path.symlink_to("/dev/null")
    out = _in_thread(lambda: load_state(path, "paper", 0.5, 1.5))
    assert out, "load_state hung"
    assert out[0] == (None, f"{path}: not a regular file")


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))


def test_state_linked_to_an_endless_device_is_not_read_to_the_end(tmp_path) -> None:
    """A symlink to /dev/zero was read until the OOM killer came (24 GB)."""
    path = tmp_path / "state.bin"
    path.symlink_to("/dev/zero")
    code = (
        "import sys; from pathlib import Path; from firmware_py.persistence import load_state; "
        f"print(load_state(Path({str(path)!r}), 'paper', 0.5, 1.5)[1])"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
        preexec_fn=_limit_memory,
    )
    assert result.returncode == 0, result.stderr[-500:]
    assert "not a regular file" in result.stdout


def test_oversized_state_is_refused_without_reading_it_all(tmp_path) -> None:
    path = tmp_path / "state.bin"
    path.write_bytes(encode_state("paper", [0.9, 1.0]) + b"\0" * 10_000_000)
    state, why = load_state(path, "paper", 0.5, 1.5)
    assert state is None and "longer than" in why


def test_a_failed_save_leaves_no_temporary_file(tmp_path) -> None:
    path = tmp_path / "state.bin"
    path.mkdir()  # a directory in the state file's place: the rename fails
    with pytest.raises(OSError):
        save_state(path, "paper", [0.9, 1.0])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.bin"]


def test_a_symlink_at_the_temporary_name_is_not_written_through(tmp_path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious", encoding="utf-8")
    path = tmp_path / "state.bin"
    (tmp_path / f".state.bin.tmp{os.getpid()}").symlink_to(victim)
    with pytest.raises(OSError):
        save_state(path, "paper", [0.9, 1.0])
    assert victim.read_text(encoding="utf-8") == "precious"
    save_state(path, "paper", [0.9, 1.0])  # the link is gone: the next save works
    assert load_state(path, "paper", 0.5, 1.5)[0] is not None


def test_the_start_removes_temporary_files_of_killed_saves(tmp_path) -> None:
    path = tmp_path / "state.bin"
    save_state(path, "paper", [0.9, 1.0])
    (tmp_path / ".state.bin.tmp12345").write_bytes(b"")  # kill -9 during a save
    (tmp_path / ".other.bin.tmp1").write_bytes(b"")  # another file's: not this one's to remove
    persistence.remove_stale_temporaries(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".other.bin.tmp1", "state.bin"]


def test_final_save_that_fails_is_not_logged_as_saved(tmp_path, caplog, monkeypatch) -> None:
    config = load_config(daemon_config(tmp_path, "unused"))

    def full(path: object, law: str, values: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(statesaver, "save_state", full)
    caplog.set_level("INFO", logger="torquecomp")
    daemon, _ = fake_daemon(config, bus=FlakyBus())
    assert run(daemon, steps_s(10)) == 0
    assert "saving state to" in caplog.text and "failed" in caplog.text
    assert "state saved to" not in caplog.text


# -- a reload that moves the state ------------------------------------------------------


def test_reload_with_a_new_state_path_saves_there(tmp_path, caplog) -> None:
    path = daemon_config(tmp_path, "unused", "")
    text = path.read_text(encoding="utf-8")
    save_state(tmp_path / "state.bin", "filtered_rls", [0.8, 0.0, 1.0, 0.0, 1.0, 1.0, 3.0])
    daemon, _ = fake_daemon(load_config(path), config_path=path, bus=FlakyBus())
    caplog.set_level(logging.INFO, logger="torquecomp")
    new = tmp_path / "moved" / "new.bin"
    path.write_text(text.replace(str(tmp_path / "state.bin"), str(new)), encoding="utf-8")
    daemon.reload_requested.set()  # handled after the first step
    run(daemon, steps_s(30))
    assert "configuration reloaded" in caplog.text
    state, why = load_state(new, "filtered_rls", 0.5, 1.5)
    assert state is not None and state.values[0] == pytest.approx(0.8), why
    assert f"state saved to {new}" in caplog.text


def test_a_refused_state_is_kept_aside_not_overwritten(tmp_path, caplog) -> None:
    """A state of another law (or version, or out of bounds) used to be replaced by the first save
    from Ĉ₀: a learned Ĉ lost for good."""
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-adv-aside")
    state = tmp_path / "state.bin"
    save_state(state, "paper", [0.81, 12.0])  # the shipped law is filtered_rls
    before = state.read_bytes()
    caplog.set_level("INFO", logger="torquecomp")
    daemon, _ = fake_daemon(load_config(path), config_path=path, bus=FlakyBus())
    run(daemon, steps_s(30))
    aside = tmp_path / "state.bin.rejected"
    assert aside.read_bytes() == before and "kept as" in caplog.text
    restored, why = load_state(state, "filtered_rls", 0.5, 1.5)  # the new law's own state
    assert restored is not None, why


def test_a_missing_state_leaves_nothing_aside(tmp_path) -> None:
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-adv-none")
    run(fake_daemon(load_config(path), config_path=path, bus=FlakyBus())[0], steps_s(20))
    assert (tmp_path / "state.bin").exists() and not (tmp_path / "state.bin.rejected").exists()


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_dbc_that_is_not_a_regular_file_is_refused_at_once(tmp_path, kind: str) -> None:
    """cantools read a FIFO until a writer came, and /dev/zero for ever: a hung start or reload."""
    dbc = tmp_path / "bus.dbc"
    if kind == "fifo":
        os.mkfifo(dbc)
    else:  # /dev/null, not /dev/zero: a regression must not leave a thread reading for ever
        dbc.symlink_to("/dev/null")
    path = daemon_config(tmp_path, f"tc-{os.getpid()}-adv-dbc")
    path.write_text(
        path.read_text(encoding="utf-8").replace(str(ROOT / "dbc" / "torquecomp_p2.dbc"), str(dbc))
    )
    config = load_config(path)
    out = _in_thread(lambda: build_compensator(config, NullSink()))
    assert out, "loading the DBC hung"
    assert isinstance(out[0], ConfigError) and out[0].found == "not a regular file", out


# -- the bus: CAN FD frames ---------------------------------------------------------------------------


class _StopOnceReceived(threading.Event):
    """A reader's stop event that is set as soon as `link` has queued a frame (or after `limit`
    receive timeouts, so that a frame that never comes fails the test instead of hanging it)."""

    def __init__(self, link: BusLink, limit: int = 200) -> None:
        super().__init__()
        self.link = link
        self.left = limit

    def is_set(self) -> bool:
        self.left -= 1
        return bool(self.link.rx_queue) or self.left < 0


def _fd_link(tmp_path, channel: str, fd: bool) -> BusLink:
    config = load_config(daemon_config(tmp_path, channel))
    return BusLink(config, (0x100,), clock=lambda: 7.0, fd=fd)


def test_an_fd_link_sends_and_receives_24_byte_can_fd_frames(tmp_path) -> None:
    """The FD contract's frames are 24 bytes: sent as CAN FD with bit rate switching, received whole."""
    channel = f"tc-{os.getpid()}-adv-fd"
    link = _fd_link(tmp_path, channel, fd=True)
    peer = can.Bus(interface="virtual", channel=channel, fd=True)
    try:
        assert link.ensure_open()
        payload = bytes(range(24))
        peer.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=payload, is_fd=True))
        link.reader(_StopOnceReceived(link))
        assert list(link.rx_queue) == [(7.0, 0x100, payload)]

        assert link.send(0x300, False, bytearray(payload[::-1]), 7.0)
        got = peer.recv(timeout=THREAD_DEADLINE_S)
        assert got is not None and got.arbitration_id == 0x300 and not got.is_extended_id
        assert (got.is_fd, got.bitrate_switch, bytes(got.data)) == (True, True, payload[::-1])
        # a classic-length frame of a mixed contract stays a classic frame
        assert link.send(0x301, False, bytearray(8), 7.0)
        got = peer.recv(timeout=THREAD_DEADLINE_S)
        assert got is not None and (got.arbitration_id, got.is_fd, len(got.data)) == (0x301, False, 8)
    finally:
        peer.shutdown()
        link.close()


def test_a_classic_link_sends_classic_frames(tmp_path) -> None:
    channel = f"tc-{os.getpid()}-adv-classic"
    link = _fd_link(tmp_path, channel, fd=False)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        assert link.ensure_open()
        assert link.send(0x300, False, bytearray(8), 7.0)
        got = peer.recv(timeout=THREAD_DEADLINE_S)
        assert got is not None and (got.is_fd, got.bitrate_switch) == (False, False)
    finally:
        peer.shutdown()
        link.close()


@pytest.mark.parametrize("fd", [False, True])
def test_the_bus_is_opened_for_can_fd_exactly_when_asked(tmp_path, monkeypatch, fd: bool) -> None:
    """SocketCAN passes FD frames only to a socket opened with python-can's fd=True."""
    opened: list[dict[str, object]] = []

    def fake_bus(**kwargs: object) -> object:
        opened.append(kwargs)
        return FlakyBus()

    monkeypatch.setattr(can, "Bus", fake_bus)
    config = load_config(daemon_config(tmp_path, "unused"))
    config = replace_bus(config, interface="socketcan")
    BusLink(config, (0x100,), fd=fd).ensure_open()
    assert len(opened) == 1 and opened[0].get("fd", False) is fd
    assert opened[0]["interface"] == "socketcan" and opened[0]["can_filters"]
