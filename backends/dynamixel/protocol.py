"""Dynamixel Protocol 2.0 packets, the X-series control table, and the CAN2DYNAMIXEL framing.

A Protocol 2.0 packet on the wire::

    FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H

LEN counts INST + params + CRC (after byte stuffing).  The CRC is CRC-16 with polynomial 0x8005,
initial value 0, no reflection, over everything before it (header included, stuffed bytes
included).  Byte stuffing: inside INST+params, every ``FF FF FD`` gets an extra ``FD`` so that a
header never appears inside a packet.  A status packet has INST = 0x55 followed by an error byte.

The serial transport talks through ROBOTIS's dynamixel-sdk; this module is what the emulated
servo chain uses to parse and answer, and what the tests check the wire format with.

CAN2DYNAMIXEL (ROBOTIS' e-Manual of the bridge): classic CAN 2.0A, standard 11-bit CAN ID = Dynamixel ID, data =
instruction byte + params (PING 01; READ 02 addrL addrH len, len <= 6; WRITE 03 addrL addrH
data, <= 5 bytes); the reply comes on the same ID as ``[0x55, error, data...]``; no sync/bulk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# --- packet layout -----------------------------------------------------------------------------
HEADER = bytes([0xFF, 0xFF, 0xFD, 0x00])
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # 252: largest ID a servo may have

# --- instructions ------------------------------------------------------------------------------
PING = 0x01
READ = 0x02
WRITE = 0x03
REG_WRITE = 0x04
ACTION = 0x05
FACTORY_RESET = 0x06
REBOOT = 0x08
STATUS = 0x55
SYNC_READ = 0x82
SYNC_WRITE = 0x83
BULK_READ = 0x92
BULK_WRITE = 0x93

# --- status error byte: bit 7 = hardware alert, bits 0..6 = a processing error number -------
ERR_ALERT = 0x80
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7
ERROR_NAMES = {
    ERR_RESULT_FAIL: "instruction failed",
    ERR_INSTRUCTION: "undefined or wrong instruction",
    ERR_CRC: "CRC error in the instruction it received",
    ERR_DATA_RANGE: "data out of range",
    ERR_DATA_LENGTH: "wrong data length",
    ERR_DATA_LIMIT: "data beyond a limit",
    ERR_ACCESS: "address not accessible",
}

# --- X-series control table (XM430/XM540/XH430..., firmware for Protocol 2.0) --------------------
# name: (address, size in bytes)
ADDR_MODEL_NUMBER = 0  # 2 B
ADDR_FIRMWARE = 6  # 1 B
ADDR_ID = 7  # 1 B
ADDR_BAUD_RATE = 8  # 1 B
ADDR_OPERATING_MODE = 11  # 1 B: 3 = position, 4 = extended position, 16 = PWM...
ADDR_VELOCITY_LIMIT = 44  # 4 B, 0.229 rpm per unit
ADDR_MAX_POSITION_LIMIT = 48  # 4 B
ADDR_MIN_POSITION_LIMIT = 52  # 4 B
ADDR_TORQUE_ENABLE = 64  # 1 B
ADDR_LED = 65  # 1 B
ADDR_STATUS_RETURN_LEVEL = 68  # 1 B
ADDR_HARDWARE_ERROR = 70  # 1 B
ADDR_POSITION_P_GAIN = 84  # 2 B
ADDR_PROFILE_VELOCITY = 112  # 4 B, 0.229 rpm per unit, 0 = as fast as the velocity limit
ADDR_GOAL_POSITION = 116  # 4 B
ADDR_MOVING = 122  # 1 B
ADDR_PRESENT_VELOCITY = 128  # 4 B (signed)
ADDR_PRESENT_POSITION = 132  # 4 B (signed)
ADDR_PRESENT_TEMPERATURE = 146  # 1 B
EEPROM_END = 64  # addresses below are EEPROM: writable only with torque off
CONTROL_TABLE_SIZE = 256

OPERATING_MODE_POSITION = 3
OPERATING_MODE_EXTENDED_POSITION = 4
MODEL_XM430_W350 = 1020
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # rad/s per velocity unit

# Hardware Error Status (address 70) bits
HARDWARE_ERROR_BITS = {
    0x01: "input voltage error",
    0x04: "overheating",
    0x08: "motor encoder error",
    0x10: "electrical shock",
    0x20: "overload",
}

# --- position units ------------------------------------------------------------------------------
TICKS_PER_REV = 4096
CENTER_TICK = 2048  # 2048 ticks = 0 rad
POSITION_MIN_TICK = 0
POSITION_MAX_TICK = TICKS_PER_REV - 1


def rad_to_ticks(angle: float) -> int:
    """Servo angle (rad, 0 = centre) -> goal position ticks."""
    return int(round(CENTER_TICK + angle * TICKS_PER_REV / (2 * math.pi)))


def ticks_to_rad(ticks: int) -> float:
    return (ticks - CENTER_TICK) * (2 * math.pi) / TICKS_PER_REV


def to_signed32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


def u32(v: int) -> bytes:
    return (int(v) & 0xFFFFFFFF).to_bytes(4, "little")


def describe_error(error: int, hardware_status: int | None = None) -> str:
    """Readable text for a status packet's error byte (and Hardware Error Status if read)."""
    parts = []
    num = error & ~ERR_ALERT
    if num:
        parts.append(ERROR_NAMES.get(num, f"unknown error {num}"))
    if error & ERR_ALERT:
        if hardware_status:
            bits = [name for bit, name in HARDWARE_ERROR_BITS.items() if hardware_status & bit]
            parts.append("hardware error: " + (", ".join(bits) or f"status 0x{hardware_status:02x}"))
        else:
            parts.append("hardware error (alert bit set)")
    return "; ".join(parts) or "no error"


# --- CRC ---------------------------------------------------------------------------------------
def _make_crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    """CRC-16, polynomial 0x8005, initial value 0, no reflection (Dynamixel Protocol 2.0)."""
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


# --- byte stuffing -------------------------------------------------------------------------------
def stuff(body: bytes) -> bytes:
    """``FF FF FD`` -> ``FF FF FD FD`` inside INST+params (``body``), as the SDK does.

    Only bytes of the body are looked at: the two bytes before it are the length field, which
    would need a 65 535-byte packet to read ``FF FF``.
    """
    out = bytearray()
    for b in body:
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            out.append(0xFD)
    return bytes(out)


def unstuff(body: bytes) -> bytes:
    """Inverse of :func:`stuff`: drop the ``FD`` that follows each ``FF FF FD``."""
    out = bytearray()
    i = 0
    while i < len(body):
        b = body[i]
        out.append(b)
        if b == 0xFD and len(out) >= 3 and out[-3] == 0xFF and out[-2] == 0xFF:
            if i + 1 < len(body) and body[i + 1] == 0xFD:
                i += 1  # the stuffed byte
        i += 1
    return bytes(out)


# --- packets ---------------------------------------------------------------------------------
class PacketError(ValueError):
    """A malformed packet: bad header, bad length, bad CRC."""


@dataclass(frozen=True)
class Packet:
    """An unstuffed Protocol 2.0 packet.  For a status packet, ``error`` is set and ``params``
    holds what follows the error byte."""

    id: int
    instruction: int
    params: bytes = b""
    error: int | None = None

    @property
    def is_status(self) -> bool:
        return self.instruction == STATUS


def build_packet(dxl_id: int, instruction: int, params: bytes = b"") -> bytes:
    """A complete instruction (or status, with the error byte first in params) packet."""
    if not 0 <= dxl_id <= 0xFE:
        raise ValueError(f"Dynamixel ID {dxl_id} out of range 0..254")
    body = stuff(bytes([instruction]) + bytes(params))
    length = len(body) + 2
    pkt = HEADER + bytes([dxl_id, length & 0xFF, length >> 8]) + body
    crc = crc16(pkt)
    return pkt + bytes([crc & 0xFF, crc >> 8])


def build_status(dxl_id: int, error: int = 0, params: bytes = b"") -> bytes:
    return build_packet(dxl_id, STATUS, bytes([error]) + bytes(params))


def parse_packet(raw: bytes) -> Packet:
    """Parse one complete packet (exact bytes, header included).  Raises PacketError."""
    raw = bytes(raw)
    if len(raw) < 10 or raw[:4] != HEADER:
        raise PacketError(f"not a Protocol 2.0 packet: {raw[:8].hex(' ')}")
    length = raw[5] | (raw[6] << 8)
    if len(raw) != 7 + length:
        raise PacketError(f"length field says {length} but packet has {len(raw) - 7} bytes after it")
    crc = raw[-2] | (raw[-1] << 8)
    if crc16(raw[:-2]) != crc:
        raise PacketError(f"CRC mismatch (got 0x{crc:04x}, expected 0x{crc16(raw[:-2]):04x})")
    body = unstuff(raw[7:-2])
    inst = body[0]
    if inst == STATUS:
        if len(body) < 2:
            raise PacketError("status packet without an error byte")
        return Packet(raw[4], inst, body[2:], body[1])
    return Packet(raw[4], inst, body[1:])


class PacketReader:
    """Incremental splitter of a byte stream into packets (what a servo's UART does).

    ``feed(bytes)`` returns the list of packets completed, as ``(raw, Packet | PacketError)``;
    garbage before a header is skipped.
    """

    def __init__(self):
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[tuple[bytes, Packet | PacketError]]:
        self.buf.extend(data)
        out = []
        while True:
            i = self.buf.find(HEADER[:3])
            if i < 0:
                del self.buf[: max(0, len(self.buf) - 2)]  # keep a possible partial header
                return out
            del self.buf[:i]
            if len(self.buf) < 7:
                return out
            length = self.buf[5] | (self.buf[6] << 8)
            if self.buf[3] != 0 or length < 3 or length > 1024:
                del self.buf[:1]  # false header, resynchronise
                continue
            if len(self.buf) < 7 + length:
                return out
            raw = bytes(self.buf[: 7 + length])
            del self.buf[: 7 + length]
            try:
                out.append((raw, parse_packet(raw)))
            except PacketError as e:
                out.append((raw, e))


# --- instruction helpers (what the tests and the emulator use) ----------------------------------
def ping_packet(dxl_id: int) -> bytes:
    return build_packet(dxl_id, PING)


def read_packet(dxl_id: int, address: int, length: int) -> bytes:
    return build_packet(dxl_id, READ, address.to_bytes(2, "little") + length.to_bytes(2, "little"))


def write_packet(dxl_id: int, address: int, data: bytes) -> bytes:
    return build_packet(dxl_id, WRITE, address.to_bytes(2, "little") + bytes(data))


def sync_read_packet(address: int, length: int, ids: list[int]) -> bytes:
    return build_packet(BROADCAST_ID, SYNC_READ, address.to_bytes(2, "little") + length.to_bytes(2, "little") + bytes(ids))


def sync_write_packet(address: int, length: int, data: dict[int, bytes]) -> bytes:
    params = bytearray(address.to_bytes(2, "little") + length.to_bytes(2, "little"))
    for dxl_id, d in data.items():
        if len(d) != length:
            raise ValueError(f"sync write data for ID {dxl_id} has {len(d)} bytes, not {length}")
        params.append(dxl_id)
        params.extend(d)
    return build_packet(BROADCAST_ID, SYNC_WRITE, bytes(params))


def parse_sync_write(params: bytes) -> tuple[int, int, dict[int, bytes]]:
    """params of a SYNC_WRITE -> (address, length, {id: data})."""
    if len(params) < 4:
        raise PacketError("sync write too short")
    address = params[0] | (params[1] << 8)
    length = params[2] | (params[3] << 8)
    rest = params[4:]
    if length == 0 or len(rest) % (length + 1):
        raise PacketError(f"sync write of {len(rest)} bytes is not a whole number of (ID + {length}) records")
    data = {rest[i]: bytes(rest[i + 1 : i + 1 + length]) for i in range(0, len(rest), length + 1)}
    return address, length, data


def parse_sync_read(params: bytes) -> tuple[int, int, list[int]]:
    if len(params) < 5:
        raise PacketError("sync read too short")
    return params[0] | (params[1] << 8), params[2] | (params[3] << 8), list(params[4:])


# --- CAN2DYNAMIXEL framing ----------------------------------------------------------------------
CAN_MAX_READ = 6
CAN_MAX_WRITE = 5
CAN_MAX_ID = 0x7FF


def can_ping(dxl_id: int) -> bytes:
    return bytes([PING])


def can_read(address: int, length: int) -> bytes:
    if not 1 <= length <= CAN_MAX_READ:
        raise ValueError(f"CAN2DYNAMIXEL reads 1..{CAN_MAX_READ} bytes, not {length}")
    return bytes([READ, address & 0xFF, address >> 8, length])


def can_write(address: int, data: bytes) -> bytes:
    if not 1 <= len(data) <= CAN_MAX_WRITE:
        raise ValueError(f"CAN2DYNAMIXEL writes 1..{CAN_MAX_WRITE} bytes, not {len(data)}")
    return bytes([WRITE, address & 0xFF, address >> 8]) + bytes(data)


def can_reply(error: int, data: bytes = b"") -> bytes:
    if len(data) > 6:
        raise ValueError("a CAN reply carries at most 6 data bytes")
    return bytes([STATUS, error]) + bytes(data)


def parse_can_reply(data: bytes) -> tuple[int, bytes]:
    """``[0x55, error, data...]`` -> (error, data).  Raises PacketError if not a reply."""
    data = bytes(data)
    if len(data) < 2 or data[0] != STATUS:
        raise PacketError(f"not a CAN2DYNAMIXEL reply: {data.hex(' ')}")
    return data[1], data[2:]
