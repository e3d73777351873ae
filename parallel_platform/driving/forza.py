"""Forza "Data Out" (Motorsport 7 and 2023, Horizon 4-6): the Sled part of Sled and Dash."""

import struct

import numpy as np

from parallel_platform.driving.motion import STANDARD_GRAVITY, VehicleMotion
from parallel_platform.driving.packets import apply_signs, finite, PacketError

#: The Sled fields up to the angles: IsRaceOn, TimestampMS, three engine speeds, then
#: acceleration, velocity, angular velocity (each x, y, z) and yaw, pitch, roll.
SLED_HEAD = struct.Struct('<iI3f9f3f')
#: Datagram sizes [bytes]: Sled; Dash of Motorsport 7; Horizon 4, 5 and 6; Motorsport (2023).
SIZES = {232: 'Sled', 311: 'Dash (Motorsport 7)', 324: 'Dash (Horizon 4-6)',
         331: 'Dash (Motorsport 2023)'}


class ForzaDataOutDecoder:
    """Forza "Data Out" (Settings > Gameplay & HUD > UDP Race Telemetry), Sled or Dash format.

    Source: Turn 10's "Forza Motorsport Data Out Documentation" (and the
    Horizon 6 one): one-way UDP at 60 packets/s (Horizon: the frame rate),
    little-endian; every format starts with the 232-byte Sled structure,
    which Turn 10 made for motion sleds::

        0  s32 IsRaceOn (0 in menus or paused)   4  u32 TimestampMS
        8  f32 EngineMaxRpm, EngineIdleRpm, CurrentEngineRpm
        20 f32 AccelerationX, Y, Z      [m/s^2]  car's local space: X right, Y up, Z forward
        32 f32 VelocityX, Y, Z          [m/s]    the same axes
        44 f32 AngularVelocityX, Y, Z   [rad/s]  the same axes: X pitch, Y yaw, Z roll
        56 f32 Yaw, Pitch, Roll         [rad]

    Conversion (from the layout only; not confirmed on a live game):
    acceleration ``[Z, -X, Y]`` in the vehicle frame, taken as the
    kinematic acceleration (``acceleration_includes_gravity=False``: +g is
    added along the vehicle's z, slopes not cued); the local axes are
    left-handed (X right, Y up, Z forward, as Direct3D's), so a rate by
    their own rule is ``[-Z, X, -Y]`` about the vehicle's (a mirrored axial
    vector). ``signs`` flips any axis. ``IsRaceOn = 0`` raises
    ``no_player_car`` (nothing is being driven).
    """

    name = 'forza'
    default_port = 5555     # the game has no default ("Data Out IP Port"): set both alike

    def __init__(self, signs=(1, 1, 1, 1, 1, 1), acceleration_includes_gravity=False,
                 gravity=STANDARD_GRAVITY):
        self.signs = np.asarray(signs, dtype=float)
        self.acceleration_includes_gravity = acceleration_includes_gravity
        self.gravity = gravity
        self.format = None

    def reset(self):
        """Stateless; present for a uniform decoder interface."""

    def diagnostics(self):
        """The packet format the game sends (Sled or one of the Dash sizes)."""
        return {'forza_format': self.format or 'none yet'}

    def decode(self, data):
        """Decode one datagram into a :class:`VehicleMotion`, or raise PacketError."""
        if len(data) < min(SIZES):
            raise PacketError('truncated', f'Forza: {len(data)} bytes, Sled needs 232')
        if len(data) not in SIZES:
            raise PacketError('malformed', f'Forza: {len(data)} bytes is none of '
                              f'{", ".join(f"{size} ({name})" for size, name in SIZES.items())}')
        self.format = SIZES[len(data)]
        is_race_on, _, *values = SLED_HEAD.unpack_from(data, 0)
        if is_race_on == 0:
            raise PacketError('no_player_car', 'Forza: not racing (IsRaceOn 0: in the menus '
                              'or paused)')
        acceleration = finite(values[3:6], 'Forza acceleration')
        rates = finite(values[9:12], 'Forza angular velocity')
        specific_force = np.array([acceleration[2], -acceleration[0], acceleration[1]])
        if not self.acceleration_includes_gravity:
            specific_force[2] += self.gravity
        angular_velocity = np.array([-rates[2], rates[0], -rates[1]])
        return apply_signs(VehicleMotion(specific_force, angular_velocity), self.signs)
