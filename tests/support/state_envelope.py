"""The header the guards put in front of a serialized FMU state (build_scripts/cstr_cosim/fmu_build/guard/guard_core.c):
an 8-byte magic, the GUID zero-padded to 64 bytes, the length of the model's bytes (8), the
CRC-32 (4) of all that follows it, the guard's state machine state when the state was taken
(4), then the model's bytes (JSON). For the tests that craft states as anyone can."""

import struct
import zlib

HEADER = 8 + 64 + 8 + 4 + 4


def payload(data):
    """The model's bytes of a serialized state."""
    return data[HEADER:]


def envelope(good, payload, saved_state=None):
    """``payload`` behind the header of the serialized state ``good`` (its saved state machine
    state, or ``saved_state``), the length and CRC-32 recomputed: what anyone can make."""
    header = bytearray(good[:HEADER])
    if saved_state is not None:
        header[84:88] = struct.pack("<i", saved_state)
    header[72:80] = struct.pack("<Q", len(payload))
    header[80:84] = struct.pack("<I", zlib.crc32(bytes(header[84:88]) + payload) & 0xFFFFFFFF)
    return bytes(header) + payload
