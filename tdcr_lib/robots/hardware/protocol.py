"""The tendon-motor serial protocol: framing, checksums and message types.

A lab writes firmware against this page; :class:`~tdcr_lib.robots.hardware.fake_firmware.FakeFirmware`
is a reference implementation in Python (the tests run the driver against it on a
pseudo-terminal).

**Frames.** One ASCII line per message, ``\\n``-terminated (a ``\\r`` before it is
ignored), at most :data:`MAX_LINE` bytes::

    <BODY>*<CRC>\\n        e.g.  MOVE 17 0 1500 -1500 0 0 0 0 0 0*3F2A

``BODY`` is space-separated tokens: a command word, a sequence number ``0..65535`` and
integer arguments. ``CRC`` is CRC-16/CCITT-FALSE (polynomial 0x1021, initial value
0xFFFF, no reflection, no final XOR) of the bytes of ``BODY``, as four upper-case hex
digits (Python: ``binascii.crc_hqx(body, 0xFFFF)``; a 10-line loop in C).

**Commands (host -> firmware) and replies (firmware -> host).** Every command gets
exactly one reply carrying the same sequence number:

========================  ==========================================  ============================
command                    meaning                                      reply
========================  ==========================================  ============================
``PING seq``               who are you                                  ``PONG seq version channels``
``MOVE seq c1 .. cn``      go to these channel targets (integer         ``ACK seq``
                           micrometres of tendon/extension travel)
``READ seq``               report the channels' measured positions      ``POS seq c1 .. cn``
``STOP seq``               stop every motor now (hold, no new motion)   ``ACK seq``
========================  ==========================================  ============================

A command the firmware cannot execute (bad checksum, unknown word, wrong argument
count, a target outside its travel limits) gets ``ERR seq code text`` with ``code``
one of :data:`ERROR_CODES`; ``seq`` is ``0`` if the command could not be parsed. The
firmware must also stop every motor by itself when no valid command arrived for its
watchdog period (the host sends at least one command per control step; 500 ms is a
sensible watchdog).
"""

from __future__ import annotations

import binascii

__all__ = ["ProtocolError", "crc16", "encode", "decode", "MAX_LINE", "ERROR_CODES", "COMMANDS", "REPLIES"]

MAX_LINE = 256
COMMANDS = ("PING", "MOVE", "READ", "STOP")
REPLIES = ("PONG", "ACK", "POS", "ERR")
ERROR_CODES = {1: "bad checksum", 2: "unknown command", 3: "bad arguments", 4: "target out of range", 5: "motor fault"}


class ProtocolError(RuntimeError):
    """A frame that does not follow the protocol (the message names what and why)."""


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (check value: ``crc16(b"123456789") == 0x29B1``)."""
    return binascii.crc_hqx(data, 0xFFFF)


def encode(word: str, seq: int, *args: int | str) -> bytes:
    """One frame ``b"WORD seq a1 .. an*CRC\\n"``."""
    if not (0 <= int(seq) <= 0xFFFF):
        raise ValueError(f"sequence number must be in 0..65535, got {seq}")
    body = " ".join([word, str(int(seq)), *(str(a) for a in args)]).encode("ascii")
    frame = body + b"*%04X\n" % crc16(body)
    if len(frame) > MAX_LINE:
        raise ValueError(f"frame of {len(frame)} bytes exceeds the protocol's {MAX_LINE}")
    return frame


def decode(line: bytes) -> tuple[str, int, list[str]]:
    """``b"WORD seq a1 .. an*CRC\\n"`` -> ``(word, seq, [a1 .. an])``; raises
    :class:`ProtocolError` naming the fault (missing terminator, no or bad checksum,
    bad sequence number)."""
    shown = line[:80].decode("ascii", "replace")
    if not line.endswith(b"\n"):
        raise ProtocolError(f"incomplete frame {shown!r} (no newline terminator)")
    text = line.rstrip(b"\r\n")
    body, star, crc = text.rpartition(b"*")
    if not star or len(crc) != 4:
        raise ProtocolError(f"frame {shown!r} has no '*XXXX' checksum")
    try:
        got = int(crc, 16)
    except ValueError:
        raise ProtocolError(f"frame {shown!r} has a non-hex checksum {crc!r}") from None
    want = crc16(body)
    if got != want:
        raise ProtocolError(f"bad checksum in frame {shown!r}: got {got:04X}, computed {want:04X}")
    try:
        tokens = body.decode("ascii").split()
    except UnicodeDecodeError:
        raise ProtocolError(f"frame {shown!r} is not ASCII") from None
    if len(tokens) < 2:
        raise ProtocolError(f"frame {shown!r} lacks a command word and sequence number")
    try:
        seq = int(tokens[1])
    except ValueError:
        raise ProtocolError(f"frame {shown!r} has a non-integer sequence number {tokens[1]!r}") from None
    return tokens[0], seq, tokens[2:]
