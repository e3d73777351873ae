"""What every telemetry decoder shares: the packet error with its kind, and the field checks."""

import numpy as np

from parallel_platform.driving.motion import VehicleMotion

#: Kinds of :class:`PacketError`, each counted by the receiver under this name.
PACKET_ERROR_KINDS = ('truncated', 'malformed', 'foreign', 'no_player_car', 'incomplete')


class PacketError(ValueError):
    """A datagram is not a usable motion packet; ``kind`` says why.

    ``kind`` is one of :data:`PACKET_ERROR_KINDS`: ``'truncated'`` (shorter
    than the published layout), ``'malformed'`` (right source, impossible
    content: wrong size, non-finite values, index out of range),
    ``'foreign'`` (another protocol, version or packet type),
    ``'no_player_car'`` (a well-formed packet without a car to follow: the
    game is spectating) or ``'incomplete'`` (well-formed, but the game was
    not told to send what the cue needs; the message says how to enable it).
    """

    def __init__(self, kind, message):
        if kind not in PACKET_ERROR_KINDS:
            raise ValueError(f'packet error kind {kind!r} is not one of '
                             f'{", ".join(PACKET_ERROR_KINDS)}')
        super().__init__(message)
        self.kind = kind


def finite(values, name):
    """``values`` as a float array, or PacketError('malformed') naming ``name`` if any is not
    finite."""
    values = np.asarray(values, dtype=float)
    if not np.all(np.isfinite(values)):
        raise PacketError('malformed', f'{name}: non-finite value')
    return values


def apply_signs(motion, signs):
    """``motion`` with each of its six axes (force x, y, z, rate x, y, z) multiplied by
    ``signs``."""
    signs = np.asarray(signs, dtype=float)
    return VehicleMotion(motion.specific_force * signs[:3], motion.angular_velocity * signs[3:])
