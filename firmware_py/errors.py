"""The project's error types. Command-line entry points turn them into one line on stderr and exit 2."""

from __future__ import annotations


class TorquecompError(Exception):
    """Base of every error the project raises on purpose."""


class ConfigError(TorquecompError):
    """A configuration, DBC or mapping problem: names the file, the key, what was found and expected."""

    def __init__(self, file: str, key: str, found: str, expected: str) -> None:
        self.file = file
        self.key = key
        self.found = found
        self.expected = expected
        where = f"{file}: {key}" if key else file
        super().__init__(f"{where}: found {found}, expected {expected}")


class LogFormatError(TorquecompError):
    """A log file that cannot be read at all (unknown suffix, unreadable, not the format it claims)."""


class CommandUnavailable(TorquecompError):
    """A plug-in subcommand that cannot run in this installation; the message says what it needs."""
