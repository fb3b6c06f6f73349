"""What a MAVLink connection string may look like: pymavlink's forms, checked before
pymavlink is handed one (it reads a misspelt scheme as a UDP address and a file as a log
to replay, and the link would then retry for ever without a word)."""

from __future__ import annotations

from pathlib import Path

#: pymavlink's connection-string schemes that take HOST:PORT (``udp:`` is its legacy
#: form, the direction left to the caller).
NETWORK_SCHEMES = ("udpin:", "udpout:", "udpbcast:", "udp:", "tcpin:", "tcp:")
#: Schemes pymavlink has besides those, taken as they are.
OTHER_SCHEMES = ("uds:", "unix:", "mcast:", "ws:", "wss:", "wsserver:")
#: What pymavlink opens as a recorded log to replay, not as a link.
LOG_SUFFIXES = (".tlog", ".bin", ".log", ".px4log", ".mavlink", ".raw", ".csv")
CONNECTION_FORMS = ("udpin:0.0.0.0:14550 (listen), udpout:HOST:PORT, tcp:HOST:PORT, "
                    "tcpin:0.0.0.0:PORT, or a serial device such as /dev/ttyUSB0,57600")


def connection_problem(connection: str) -> str | None:
    """What is wrong with a MAVLink connection string, or None if it has the form of
    one. pymavlink takes a misspelt scheme for a UDP address and a log file for a
    recording to replay, and the link would retry either for ever without a word."""
    c = connection.strip()
    if c.startswith(NETWORK_SCHEMES):
        scheme, _, address = c.partition(":")
        host, sep, port = address.rpartition(":")
        if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            example = "0.0.0.0:14550" if scheme.endswith("in") else "127.0.0.1:14550"
            return f"{scheme}: wants HOST:PORT after it, e.g. {scheme}:{example}"
        return None
    if c.startswith(OTHER_SCHEMES):
        return None
    if c.lower().endswith(LOG_SUFFIXES) or c.lower().startswith("csv:") or \
            Path(c).is_file():
        return "a log file or a regular file, not a link to an autopilot: use " + \
            CONNECTION_FORMS
    if ":" in c and not c.upper().startswith("COM"):
        host, _, port = c.rpartition(":")
        if host and ":" not in host and "/" not in host and port.isdigit():
            return None  # HOST:PORT, pymavlink's UDP
        return f"no such scheme {c.partition(':')[0] + ':'!r}: use {CONNECTION_FORMS}"
    device, sep, baud = c.partition(",")
    if sep and not (baud.isdigit() and int(baud) > 0):
        return f"the baud after the comma must be a number (e.g. {device},57600)"
    return None
