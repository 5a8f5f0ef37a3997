"""Classic little-endian CDR, the bytes rmw publishes and bags hold, for the messages the simulator
pre-serializes (``publish(bytes)``): its state (:class:`gn_ros.messages.StateSerializer`) and its scene
markers (:mod:`gn_ros.visual`). Needs nothing of ROS.

Only what those messages use: fixed-size values, strings, byte and double sequences, headers.
Alignment counts from ``start``, the offset of the first byte within the message body (after the
4-byte encapsulation header), so a piece can be written on its own and placed later.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

ENCAPSULATION = b"\x00\x01\x00\x00"
"""The header before every body: CDR, little endian."""


class CdrWriter:
    """Appends CDR values to ``data``, aligned as if ``data`` began at body offset ``start``."""

    def __init__(self, start: int = 0) -> None:
        self.start = start
        self.data = bytearray()

    @property
    def end(self) -> int:
        """Body offset just after what is written."""
        return self.start + len(self.data)

    def align(self, size: int) -> None:
        self.data += bytes(-self.end % size)

    def pack(self, fmt: str, *values: float | int | bool, size: int) -> None:
        """``struct`` format ``fmt`` (little endian), aligned to ``size`` bytes first."""
        self.align(size)
        self.data += struct.pack("<" + fmt, *values)

    def uint32(self, value: int) -> None:
        self.pack("I", value, size=4)

    def string(self, text: str) -> None:
        encoded = text.encode()
        self.uint32(len(encoded) + 1)
        self.data += encoded + b"\x00"

    def octets(self, values: bytes | Sequence[int]) -> None:
        self.uint32(len(values))
        self.data += bytes(values)

    def doubles(self, values: np.ndarray | Sequence[float]) -> None:
        """A float64 sequence (its length, then the values; the padding only if there is a value)."""
        array = np.asarray(values, dtype="<f8").reshape(-1)
        self.uint32(array.size)
        if array.size:
            self.align(8)
            self.data += array.tobytes()

    def header(self, header: object) -> None:
        """A ``std_msgs/Header``: stamp (sec, nanosec), frame_id."""
        self.pack("iI", header.stamp.sec, header.stamp.nanosec, size=4)  # type: ignore[attr-defined]
        self.string(header.frame_id)  # type: ignore[attr-defined]


def state_global_step(data: bytes) -> int:
    """``global_step`` of a serialized ``gn_interfaces/msg/RobotState`` (encapsulation header included).

    Reads only the fields before it (header, robot, episode, step), so a recorder can follow the step
    count of the bytes it writes without deserializing whole messages. ValueError on bytes too short.
    """
    body = memoryview(data)[len(ENCAPSULATION) :]
    offset = 8  # stamp: sec, nanosec
    for _ in range(2):  # header.frame_id, robot: uint32 length (with the NUL), then the bytes
        offset += -offset % 4
        if offset + 4 > len(body):
            raise ValueError("not a RobotState: too short")
        (length,) = struct.unpack_from("<I", body, offset)
        offset += 4 + length
    offset += -offset % 4 + 4  # episode: uint32
    offset += -offset % 8 + 8  # step: uint64
    if offset + 8 > len(body):
        raise ValueError("not a RobotState: too short")
    return struct.unpack_from("<Q", body, offset)[0]
