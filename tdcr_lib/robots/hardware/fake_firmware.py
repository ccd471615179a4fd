"""A reference implementation of the motor firmware, in Python, on a pseudo-terminal.

It is what the tests drive the real :class:`~tdcr_lib.robots.hardware.motors.TendonMotorDriver`
(real pyserial) against, and a readable model for a lab writing the microcontroller
side of :mod:`.protocol`. ``fault`` injects the failures a real line has:

* ``"silent"``: never replies (unplugged, crashed, wrong baud rate);
* ``"bad_checksum"``: replies with a corrupted checksum;
* ``"malformed"``: replies with garbage that is not a frame;
* ``"truncated"``: replies without the newline terminator;
* ``"wrong_seq"``: answers with another sequence number;
* ``"refuse"``: answers ``MOVE`` with ``ERR .. 5 motor fault``.

Faults hit the commands named in ``fault_on`` (default ``MOVE`` and ``READ``) from the
``fault_after``-th such command on; ``STOP`` is always executed (the motors stop) even
when its reply is faulty, like firmware that acts first and answers after.
"""

from __future__ import annotations

import os
import select
import threading
import tty

from .protocol import MAX_LINE, ProtocolError, decode, encode

__all__ = ["FakeFirmware"]

FAULTS = (None, "silent", "bad_checksum", "malformed", "truncated", "wrong_seq", "refuse")


class FakeFirmware:
    """``with FakeFirmware(9) as fw: driver = TendonMotorDriver(fw.port, 9)``."""

    version = "fake-1.0"

    def __init__(
        self,
        n_channels: int,
        *,
        limit_um: int = 100_000,
        fault: str | None = None,
        fault_on: tuple[str, ...] = ("MOVE", "READ"),
        fault_after: int = 0,
        watchdog_s: float | None = None,
    ) -> None:
        if fault not in FAULTS:
            raise ValueError(f"fault must be one of {FAULTS}, got {fault!r}")
        self.n_channels, self.limit_um = int(n_channels), int(limit_um)
        self.fault, self.fault_on, self.fault_after = fault, tuple(fault_on), int(fault_after)
        self.watchdog_s = watchdog_s
        self.positions = [0] * self.n_channels
        self.targets = [0] * self.n_channels
        self.moving = False
        """True while motion is commanded; False after STOP or the watchdog."""
        self.log: list[str] = []
        """Every received command word, in order (``"STOP"`` etc.)."""
        self.watchdog_trips = 0
        self._counts: dict[str, int] = {}
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ firmware
    def _faulty(self, word: str) -> bool:
        if self.fault is None or word not in self.fault_on:
            return False
        n = self._counts.get(word, 0)
        self._counts[word] = n + 1
        return n >= self.fault_after

    def _reply(self, frame: bytes, word: str, faulty: bool) -> None:
        if faulty:
            if self.fault == "silent":
                return
            if self.fault == "bad_checksum":
                frame = frame[:-5] + (b"0000" if not frame.endswith(b"0000\n") else b"1111") + b"\n"
            elif self.fault == "malformed":
                frame = b"\x07garbage%%\n"
            elif self.fault == "truncated":
                frame = frame[:-1]
        os.write(self._master, frame)

    def _handle(self, line: bytes) -> None:
        try:
            word, seq, args = decode(line)
        except ProtocolError as exc:
            code = 1 if "checksum" in str(exc) else 3
            os.write(self._master, encode("ERR", 0, code, "unparsed"))
            return
        self.log.append(word)
        faulty = self._faulty(word)
        out_seq = (seq + 1) & 0xFFFF if faulty and self.fault == "wrong_seq" else seq
        if word == "STOP":
            self.moving = False
            self.targets = list(self.positions)
            self._reply(encode("ACK", out_seq), word, faulty)
        elif word == "PING":
            self._reply(encode("PONG", out_seq, self.version, self.n_channels), word, faulty)
        elif word == "READ":
            self._reply(encode("POS", out_seq, *self.positions), word, faulty)
        elif word == "MOVE":
            if faulty and self.fault == "refuse":
                self.moving = False
                os.write(self._master, encode("ERR", seq, 5, "motor fault"))
                return
            try:
                targets = [int(a) for a in args]
            except ValueError:
                targets = []
            if len(targets) != self.n_channels:
                os.write(self._master, encode("ERR", seq, 3, f"expected {self.n_channels} targets"))
                return
            if any(abs(t) > self.limit_um for t in targets):
                os.write(self._master, encode("ERR", seq, 4, "target out of range"))
                return
            self.targets, self.moving = targets, True
            self.positions = list(targets)  # ideal motors: there by the next READ
            self._reply(encode("ACK", out_seq), word, faulty)
        else:
            os.write(self._master, encode("ERR", seq, 2, "unknown command"))

    def _serve(self) -> None:
        buf = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._master], [], [], self.watchdog_s or 0.05)
            if not ready:
                if self.watchdog_s is not None and self.moving:
                    self.moving = False  # no command within the watchdog period: stop by itself
                    self.watchdog_trips += 1
                continue
            try:
                chunk = os.read(self._master, 1024)
            except OSError:
                return
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                self._handle(line + b"\n")
            if len(buf) > MAX_LINE:
                buf = b""

    # ------------------------------------------------------------------ lifecycle
    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> FakeFirmware:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
