"""A serial line between two programs on one machine: two pseudo-terminals joined by a
relay that carries bytes no faster than the line's baud rate.

The autopilot's side (``autopilot_path``) is given to SITL as ``--serial0
uart:PATH:BAUD``; the companion opens ``companion_path`` as it would a USB adapter or a
UART (``/dev/pts/N,BAUD``, a pymavlink serial connection). Both ends are real tty
devices in raw mode, so the companion's serial code path (pyserial, termios) runs as on
the boat. A pseudo-terminal has no bit rate of its own; the relay paces each direction
at ``baud / 10`` bytes/s (8N1: ten bits a byte), so that a telemetry stream too rich for
the line queues up and is late as it would be on the wire.
"""

from __future__ import annotations

import os
import pty
import select
import threading
import time
import tty

#: Bits on the wire per byte, 8N1: a start bit, eight data bits, a stop bit.
BITS_PER_BYTE = 10
#: Bytes read at a time from one side: a few MAVLink messages.
CHUNK_BYTES = 512


class SerialPair:
    """Two raw pseudo-terminals relayed at ``baud``; a context manager."""

    def __init__(self, baud: int = 115200) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self.baud = baud
        self._fds: list[int] = []
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self.bytes_relayed = {"to_companion": 0, "to_autopilot": 0}
        self.autopilot_path = self.companion_path = ""

    def _open_pty(self) -> tuple[int, str]:
        master, slave = pty.openpty()
        tty.setraw(slave)
        self._fds += [master, slave]
        return master, os.ttyname(slave)

    def start(self) -> SerialPair:
        autopilot_master, self.autopilot_path = self._open_pty()
        companion_master, self.companion_path = self._open_pty()
        for src, dst, name in ((autopilot_master, companion_master, "to_companion"),
                               (companion_master, autopilot_master, "to_autopilot")):
            t = threading.Thread(target=self._relay, args=(src, dst, name), daemon=True,
                                 name=f"serial-{name}")
            t.start()
            self._threads.append(t)
        return self

    def _relay(self, src: int, dst: int, name: str) -> None:
        """Carry bytes from ``src`` to ``dst``, each chunk taking its time on the wire."""
        seconds_per_byte = BITS_PER_BYTE / self.baud
        wire_free_at = time.monotonic()
        while not self._stop.is_set():
            ready, _, _ = select.select([src], [], [], 0.2)
            if not ready:
                continue
            try:
                data = os.read(src, CHUNK_BYTES)
            except OSError:  # the other side closed its end
                time.sleep(0.05)
                continue
            wire_free_at = max(wire_free_at, time.monotonic()) + len(data) * seconds_per_byte
            delay = wire_free_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            try:
                os.write(dst, data)
            except OSError:
                continue
            self.bytes_relayed[name] += len(data)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()

    def __enter__(self) -> SerialPair:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
