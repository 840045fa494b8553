"""Dynamixel X-series arms (Protocol 2.0) over serial (ROBOTIS dynamixel-sdk) or CAN
(CAN2DYNAMIXEL bridge framing through python-can).  See docs/dynamixel.md.

    cernet generate --backend dynamixel -o config=small_arm -o port=/dev/ttyUSB0 ...
    cernet record --backend dynamixel -o transport=can -o can_interface=socketcan -o can_channel=can0 ...

Modules: ``protocol`` (packets, CRC, stuffing, control table, CAN framing), ``emulator`` (an
emulated servo chain behind a pseudo-terminal or a python-can bus), ``transport`` (serial and
CAN), ``config`` (joint map TOML), ``backend`` (DynamixelBackend).
"""

from .backend import DynamixelBackend

__all__ = ["DynamixelBackend"]
