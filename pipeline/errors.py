"""One exception hierarchy for the pipeline. Every error carries the context a user needs to
find the problem: the file, and where in it (byte offset, line, topic).

The CLI turns any ``InsgpsError`` into a one-line message and a non-zero exit; library code
never prints or exits.
"""

from __future__ import annotations

import re
from pathlib import Path

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029]")


def printable(text: str) -> str:
    """``text`` with control characters (ESC, newline, CR, DEL, C1, ...) escaped as
    ``\\xNN`` / ``\\uNNNN``: safe to print to a terminal, always one line."""
    return _CONTROL.sub(lambda m: f"\\x{ord(m.group()):02x}" if ord(m.group()) < 0x100
                        else f"\\u{ord(m.group()):04x}", text)


class InsgpsError(Exception):
    """Base of every error this project raises on purpose."""

    exit_code = 2

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        offset: int | None = None,
        line: int | None = None,
        topic: str | None = None,
    ) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.offset = offset
        self.line = line
        self.topic = topic
        super().__init__(self.one_line())

    def one_line(self) -> str:
        where = []
        if self.path is not None:
            where.append(self.path)
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.offset is not None:
            where.append(f"byte {self.offset}")
        if self.topic is not None:
            where.append(f"topic {self.topic}")
        prefix = ": ".join([", ".join(where)]) if where else ""
        # names and topics come from files and users: never a raw control character
        return printable(f"{prefix}: {self.message}" if prefix else self.message)


class InputFormatError(InsgpsError):
    """The input is not in a format we can read (unknown, or unreadable at some point)."""


class ChecksumError(InputFormatError):
    """A frame or sentence failed its checksum."""


class RecordingError(InsgpsError):
    """An MCAP recording is damaged, truncated or lacks a channel we need."""


class MissingChannelError(RecordingError):
    """A required topic is absent from the recording."""


class ConfigError(InsgpsError):
    """A configuration file or option is invalid."""


class OutputError(InsgpsError):
    """The output could not be written (disk full, permissions, ...)."""

    exit_code = 3


class AnalysisError(InsgpsError):
    """The data cannot support the requested analysis (too short, not static, saturated)."""
