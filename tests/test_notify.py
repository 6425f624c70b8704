"""systemd notification protocol over a real AF_UNIX datagram socket (path and abstract)."""

from __future__ import annotations

import os
import socket

from firmware_py.notify import Notifier


def test_notifications_reach_the_socket(tmp_path) -> None:
    path = str(tmp_path / "notify.sock")
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(path)
    server.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())})
        assert n.enabled and n.watchdog_interval_s == 1.0
        assert n.ready("C^=1.0000 state=INIT")
        assert server.recv(4096) == b"READY=1\nSTATUS=C^=1.0000 state=INIT"
        assert n.watchdog()
        assert server.recv(4096) == b"WATCHDOG=1"
        assert n.stopping()
        assert server.recv(4096) == b"STOPPING=1"
        n.close()
    finally:
        server.close()


def test_abstract_socket() -> None:
    name = f"torquecomp-test-{os.getpid()}"
    server = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    server.bind(b"\0" + name.encode())
    server.settimeout(2.0)
    try:
        n = Notifier({"NOTIFY_SOCKET": "@" + name})
        assert n.status("x=1")
        assert server.recv(4096) == b"STATUS=x=1"
        assert n.watchdog_interval_s == 0.0
    finally:
        server.close()


def test_without_systemd_everything_is_a_no_op() -> None:
    n = Notifier({})
    assert not n.enabled
    assert not n.ready() and not n.watchdog()
    # A watchdog meant for another process is not ours to feed.
    assert (
        Notifier({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "100", "WATCHDOG_PID": "1"}).watchdog_interval_s
        == 0
    )
    # A socket that is gone: a failed delivery, not an exception.
    assert not Notifier({"NOTIFY_SOCKET": "/nonexistent/socket"}).ready()
