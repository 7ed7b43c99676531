"""Runtime for the real platform: coil drivers, the board protocol and its emulator, camera capture on the
wall clock, the real-time loop and the fail-safe supervisor."""

from .driver import CoilDriver, DriverReply, LinkError, SerialCoilDriver, SimulatedCoilDriver, parse_coils_spec
from .protocol import CoilProtocol, MagmanProtocol, crc16_ccitt_false, describe_status

__all__ = [
    "CoilDriver",
    "CoilProtocol",
    "DriverReply",
    "LinkError",
    "MagmanProtocol",
    "SerialCoilDriver",
    "SimulatedCoilDriver",
    "crc16_ccitt_false",
    "describe_status",
    "parse_coils_spec",
]
