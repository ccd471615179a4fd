"""Tendon-motor driver over a serial line (pyserial), speaking :mod:`.protocol`.

:class:`TendonMotorDriver` sends one command and waits for its one reply, checking the
checksum, the sequence number and the reply type; anything else is an error that
names the port, the command and what came back. On **any** error in :meth:`move` or
:meth:`read` the driver first commands ``STOP`` (best effort: a port that went silent
cannot acknowledge it, and then the firmware's watchdog must stop the motors), then
raises. :class:`MotorMap` turns the robot's actions (m) into integer channel targets
(micrometres) for robots whose motors are not one-to-one with the actions.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .protocol import ERROR_CODES, MAX_LINE, ProtocolError, decode, encode

__all__ = ["MotorError", "MotorTimeoutError", "MotorProtocolError", "TendonMotorDriver", "MotorMap"]

log = logging.getLogger("tdcr_lib.robots.hardware.motors")


class MotorError(RuntimeError):
    """The motor controller refused a command or the line failed."""


class MotorProtocolError(MotorError, ProtocolError):
    """A reply that breaks the protocol: bad checksum, malformed, wrong sequence or type."""


class MotorTimeoutError(MotorError):
    """No (complete) reply within the timeout: a silent port, a wrong baud rate, a crash."""


@dataclass(frozen=True)
class MotorMap:
    """``channels_um = round(1e6 * matrix @ actions + offset_um)``, clipped nowhere: a
    target outside ``limits_um`` is an error (the safety layer clamps actions before).

    ``matrix (C, 3n)`` maps the action vector (m) to ``C`` motor channels (m of travel);
    the default :meth:`identity` is one channel per action."""

    matrix: tuple[tuple[float, ...], ...]
    offset_um: tuple[float, ...]
    limits_um: tuple[float, ...]

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=float)
        if m.ndim != 2 or len(self.offset_um) != m.shape[0] or len(self.limits_um) != m.shape[0]:
            raise ValueError(
                f"MotorMap: matrix {m.shape}, offset {len(self.offset_um)} and limits "
                f"{len(self.limits_um)} must agree on the channel count"
            )
        if not np.isfinite(m).all() or not all(np.isfinite(self.offset_um)) or not all(v > 0 for v in self.limits_um):
            raise ValueError("MotorMap: matrix and offsets must be finite and limits positive")

    @classmethod
    def identity(cls, n_actions: int, limit_um: float = 1e5) -> MotorMap:
        eye = tuple(tuple(float(i == j) for j in range(n_actions)) for i in range(n_actions))
        return cls(eye, (0.0,) * n_actions, (float(limit_um),) * n_actions)

    @property
    def n_channels(self) -> int:
        return len(self.offset_um)

    def channels(self, actions: np.ndarray) -> list[int]:
        a = np.asarray(actions, dtype=float).reshape(-1)
        m = np.asarray(self.matrix)
        if a.shape[0] != m.shape[1]:
            raise ValueError(f"MotorMap expects {m.shape[1]} actions, got {a.shape[0]}")
        um = 1e6 * m @ a + np.asarray(self.offset_um)
        over = np.abs(um) > np.asarray(self.limits_um)
        if over.any():
            i = int(np.argmax(over))
            raise MotorError(f"channel {i} target {um[i]:.0f} um is outside its travel +-{self.limits_um[i]:.0f} um")
        return [int(round(v)) for v in um]

    def actions(self, channels_um: Sequence[int]) -> np.ndarray:
        """Least-squares inverse: channel positions (um) -> actions (m)."""
        m = np.asarray(self.matrix)
        return np.linalg.lstsq(m, (np.asarray(channels_um, float) - np.asarray(self.offset_um)) * 1e-6, rcond=None)[0]

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.write_text(
            json.dumps({"matrix": self.matrix, "offset_um": self.offset_um, "limits_um": self.limits_um}, indent=1)
        )
        return path

    @classmethod
    def load(cls, path: str | Path) -> MotorMap:
        try:
            data = json.loads(Path(path).read_text())
            return cls(tuple(map(tuple, data["matrix"])), tuple(data["offset_um"]), tuple(data["limits_um"]))
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"cannot read a motor map from {path}: {exc}") from exc


class TendonMotorDriver:
    """The host side of the protocol. ``port``: a device (``/dev/ttyACM0``, ``COM3``), any
    pyserial URL, or an open ``serial.Serial``-like object. ``n_channels`` must match the
    firmware's ``PONG``. ``timeout`` (s) bounds each reply. Use as a context manager:
    the exit commands ``STOP`` and closes the port."""

    def __init__(self, port: Any, n_channels: int, *, baudrate: int = 115200, timeout: float = 0.2) -> None:
        import serial  # pyserial

        if isinstance(port, (str, Path)):
            try:
                self._ser = serial.serial_for_url(str(port), baudrate=baudrate, timeout=timeout, write_timeout=timeout)
            except (serial.SerialException, ValueError) as exc:
                raise MotorError(f"cannot open serial port {port!r}: {exc}") from exc
            self.port = str(port)
        else:
            self._ser, self.port = port, getattr(port, "port", repr(port))
        self.n_channels, self.timeout, self.baudrate = int(n_channels), float(timeout), int(baudrate)
        self._seq = 0
        self.stopped = False
        """True once a ``STOP`` was acknowledged and no motion commanded since."""
        self.last_targets: list[int] | None = None
        try:
            self.version, channels = self.ping()
        except MotorError:
            self._ser.close()
            raise
        if channels != self.n_channels:
            self._ser.close()
            raise MotorError(f"firmware on {self.port} drives {channels} channels, expected {self.n_channels}")

    # ------------------------------------------------------------------ transport
    def _request(self, word: str, *args: int, expect: str) -> list[str]:
        self._seq = (self._seq + 1) & 0xFFFF
        seq = self._seq
        what = f"{word} {seq}"
        try:
            self._ser.reset_input_buffer()  # a stale reply must not answer this command
            self._ser.write(encode(word, seq, *args))
            self._ser.flush()
            line = self._ser.readline(MAX_LINE + 1)
        except Exception as exc:  # serial.SerialException, OSError: the line itself failed
            if isinstance(exc, MotorError):
                raise
            raise MotorError(f"serial line {self.port} failed during {what}: {exc}") from exc
        if not line:
            raise MotorTimeoutError(
                f"no reply from {self.port} to {what} within {self.timeout} s "
                f"(firmware not running, wrong port or baud rate {self.baudrate}?)"
            )
        if not line.endswith(b"\n"):
            raise MotorTimeoutError(
                f"incomplete reply {line[:80]!r} from {self.port} to {what} within {self.timeout} s"
            )
        try:
            rword, rseq, rargs = decode(line)
        except ProtocolError as exc:
            raise MotorProtocolError(f"{self.port}, reply to {what}: {exc}") from None
        if rword == "ERR":
            code = int(rargs[0]) if rargs and rargs[0].isdigit() else -1
            raise MotorError(
                f"firmware on {self.port} refused {what}: error {code} "
                f"({ERROR_CODES.get(code, 'unknown')}) {' '.join(rargs[1:])}".rstrip()
            )
        if rseq != seq:
            raise MotorProtocolError(f"{self.port}: reply {rword} {rseq} does not answer {what}")
        if rword != expect:
            raise MotorProtocolError(f"{self.port}: expected {expect} in reply to {what}, got {rword}")
        return rargs

    def _int_args(self, args: list[str], n: int, what: str) -> list[int]:
        if len(args) != n:
            raise MotorProtocolError(f"{self.port}: {what} carries {len(args)} values, expected {n}")
        try:
            return [int(a) for a in args]
        except ValueError:
            raise MotorProtocolError(f"{self.port}: {what} carries a non-integer value in {args}") from None

    def _guarded(self, fn, *args):
        """Run ``fn``; on any error command STOP (best effort) and re-raise."""
        try:
            return fn(*args)
        except BaseException as exc:
            self._emergency_stop(exc)
            raise

    def _emergency_stop(self, cause: BaseException) -> None:
        try:
            self._request("STOP", expect="ACK")
            self.stopped = True
            log.warning("motors stopped after: %s", cause)
        except Exception as exc:  # the line is down: the firmware watchdog has to stop them
            self.stopped = False
            log.error("STOP after %r was not acknowledged (%s); relying on the firmware watchdog", cause, exc)

    # ------------------------------------------------------------------ commands
    def ping(self) -> tuple[str, int]:
        """``(firmware version, channel count)``."""
        args = self._request("PING", expect="PONG")
        if len(args) != 2 or not args[1].isdigit():
            raise MotorProtocolError(f"{self.port}: malformed PONG {args}")
        return args[0], int(args[1])

    def move(self, targets_um: Sequence[int]) -> None:
        """Command channel targets (integer micrometres)."""
        targets = [int(t) for t in targets_um]
        if len(targets) != self.n_channels:
            self._emergency_stop(ValueError("wrong target count"))
            raise ValueError(f"move needs {self.n_channels} channel targets, got {len(targets)}")
        self._guarded(self._move, targets)

    def _move(self, targets: list[int]) -> None:
        self._request("MOVE", *targets, expect="ACK")
        self.stopped, self.last_targets = False, targets

    def read(self) -> list[int]:
        """The channels' measured positions (micrometres)."""
        return self._guarded(lambda: self._int_args(self._request("READ", expect="POS"), self.n_channels, "POS"))

    def stop(self) -> None:
        """Command STOP and require its acknowledgement (raises :class:`MotorError` if it
        cannot be confirmed; the firmware watchdog is then the last line)."""
        try:
            self._request("STOP", expect="ACK")
        except MotorError:
            self.stopped = False
            raise
        self.stopped = True

    def close(self) -> None:
        """Command STOP, then close the port (a second call does nothing)."""
        if not getattr(self._ser, "is_open", True):
            return
        try:
            self.stop()
        except MotorError as exc:
            log.error("could not confirm STOP while closing %s: %s", self.port, exc)
        finally:
            self._ser.close()

    def __enter__(self) -> TendonMotorDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
