"""Reference sources of the driving simulator: profiles, or vehicle motion through the washout."""

from dataclasses import dataclass
import ipaddress
import math
import socket
import time as wall_time
from typing import Protocol

import numpy as np

from parallel_platform.config import ConfigError
from parallel_platform.driving.cueing import ClassicalWashout
from parallel_platform.driving.cueing_config import (load_cueing_config, load_mpc_config,
                                                     mpc_preset_names)
from parallel_platform.driving.motion import neutral_motion, VehicleMotion
from parallel_platform.driving.mpc_cueing import MpcCueing
from parallel_platform.driving.pcap import read_pcap
from parallel_platform.driving.profiles import make_profile, PROFILES
from parallel_platform.driving.scenarios import resolve_scenario
from parallel_platform.driving.telemetry import DECODERS, make_decoder, TelemetryReceiver

#: Source kinds of ``driving_simulator_node`` (its parameter ``source``).
SOURCES = ('profile', 'scenario', 'udp', 'vehicle_imu')
#: Telemetry decoders by name (parameter ``telemetry``).
TELEMETRY_DECODERS = tuple(DECODERS)
#: Longest wall time a replay waits for its own datagrams to come back through loopback [s].
REPLAY_SYNC_TIMEOUT = 1.0


class SourceError(ValueError):
    """A source setting that cannot be used; ``setting`` names it (the node's parameter)."""

    def __init__(self, setting, message):
        super().__init__(f'{setting}: {message}')
        self.setting = setting
        self.reason = message


@dataclass(frozen=True)
class SourceSettings:
    """What selects and configures a source; field names are the node's parameter names.

    Attributes
    ----------
    source : str
        One of :data:`SOURCES`.
    profile : str
        ``source='profile'``: one of ``PROFILES``.
    sine_amplitude : tuple of float
        ``profile='sine'``: amplitude per axis [m, m, m, rad, rad, rad].
    sine_frequency_hz : float
        ``profile='sine'`` [Hz].
    scenario : str
        ``source='scenario'``: a built-in name or a scenario file path.
    telemetry : str
        ``source='udp'``: decoder, one of :data:`TELEMETRY_DECODERS`.
    telemetry_address : str
        Address to listen on; loopback unless ``telemetry_allow_non_loopback``.
    telemetry_port : int
        UDP port; -1 the decoder's default, 0 any free port. With a replay:
        the capture's destination port to play (-1 the decoder's, 0 any); the
        receiver then listens on a free port.
    telemetry_fade_time_s : float
        A stream that starts or stops fades in or out over this time [s].
    telemetry_stale_after_s : float
        A stream (or the vehicle IMU topic) without a valid sample for this
        long counts as stopped [s].
    telemetry_allow_non_loopback : bool
        Allow a non-loopback ``telemetry_address``.
    telemetry_replay_file : str
        Non-empty: play this pcap capture of the stream in the source's time
        instead of listening to a game (see :class:`TelemetryReplay`).
    cueing_preset : str
        Washout or MPC preset of the cueing file.
    cueing_file : str
        Cueing YAML; empty: ``config/cueing.yaml``.
    """

    source: str = 'profile'
    profile: str = 'seed_steps'
    sine_amplitude: tuple = (0.0, 0.0, 0.05, 0.0, 0.0, 0.0)
    sine_frequency_hz: float = 0.5
    scenario: str = 'brake'
    telemetry: str = 'beamng'
    telemetry_address: str = '127.0.0.1'
    telemetry_port: int = -1
    telemetry_fade_time_s: float = 0.5
    telemetry_stale_after_s: float = 0.2
    telemetry_allow_non_loopback: bool = False
    telemetry_replay_file: str = ''
    cueing_preset: str = 'road_car'
    cueing_file: str = ''


class ReferenceSource(Protocol):
    """Anything that gives the platform reference for one control period after another."""

    #: Source kind, one of :data:`SOURCES`.
    name: str

    def reference(self, time):
        """The reference for ``time`` [s] from the source's start (negative: before it).

        Called exactly once per sample period (the ``rate`` of :func:`make_source`),
        in order; a washout source steps its washout on each call.

        Returns
        -------
        parallel_platform.control.DesiredState
            Base frame, pose, twist and acceleration mutually consistent.
        """

    def status(self, time):
        """``(ok, message, values)`` for the diagnostics at ``time`` [s]."""

    def close(self):
        """Release sockets."""


class ProfileSource:
    """A built-in profile (``parallel_platform.driving.profiles``): the start pose before 0.

    Parameters
    ----------
    profile : parallel_platform.driving.profiles.ReferenceProfile
    """

    name = 'profile'

    def __init__(self, profile):
        self.profile = profile
        self.calls = 0

    def reference(self, time):
        """The profile's sample nearest ``time`` [s]; the start pose at rest before 0."""
        self.calls += 1
        if time < 0.0:
            return self.profile.start_state()
        return self.profile.state_at(time)

    def status(self, time):
        """Always fine: a profile cannot go stale."""
        return True, f'profile {self.profile.name}', {'source': self.name,
                                                      'profile': self.profile.name,
                                                      'samples': self.calls}

    def close(self):
        """Nothing to release."""


class WashoutSource:
    """Vehicle motion from ``motion`` through a classical washout, one step per call.

    Parameters
    ----------
    name : str
        Source kind (``scenario``, ``udp``, ``vehicle_imu``).
    motion : object
        ``motion(time) -> VehicleMotion`` (vehicle frame), ``status(time) ->
        (ok, message, values)`` and ``close()``; asked only from time 0 on.
    washout : parallel_platform.driving.cueing.ClassicalWashout
        Stepped exactly once per :meth:`reference` call; before time 0 with
        the vehicle at rest, which keeps it at home.
    """

    def __init__(self, name, motion, washout):
        self.name = name
        self.motion = motion
        self.washout = washout
        # At rest for the washout: exactly its own gravity, so that it stays at home.
        self.neutral = neutral_motion(washout.gravity)
        self.last_motion = self.neutral

    def reference(self, time):
        """Step the washout with the vehicle motion of ``time`` [s] and return its reference."""
        motion = self.neutral if time < 0.0 else self.motion.motion(time)
        self.last_motion = motion
        return self.washout.step_motion(motion)

    def status(self, time):
        """The motion's status plus the washout's counters."""
        ok, message, values = self.motion.status(time)
        washout = self.washout
        margin = washout.smallest_crank_margin
        values = {'source': self.name, **values,
                  'cueing_preset': washout.config.name,
                  'washout_steps': washout.steps,
                  'input_limited_steps': washout.input_limited_steps,
                  'tilt_rate_limited_steps': washout.tilt_rate_limited_steps,
                  'smallest_crank_margin_deg': (math.degrees(margin) if math.isfinite(margin)
                                                else float('nan'))}
        return ok, message, values

    def close(self):
        """Close the motion's socket, if any."""
        self.motion.close()


class ScenarioMotion:
    """A scenario file played from time 0; its last sample (normally at rest) after its end."""

    def __init__(self, scenario):
        self.scenario = scenario

    def motion(self, time):
        """The scenario's vehicle motion at ``time`` [s]."""
        return self.scenario.sample(time)

    def status(self, time):
        """Playing or finished."""
        finished = time >= self.scenario.duration
        return True, f'scenario {self.scenario.name} {"finished" if finished else "playing"}', {
            'scenario': self.scenario.name, 'scenario_duration_s': self.scenario.duration,
            'finished': finished}

    def close(self):
        """Nothing to release."""


def _stream_values(counters, live, weight):
    return {'packets_accepted': counters['accepted'], 'packets_dropped': counters['dropped'],
            'packets_received': counters['received'], 'truncated': counters['truncated'],
            'malformed': counters['malformed'], 'foreign': counters['foreign'],
            'no_player_car': counters.get('no_player_car', 0),
            'incomplete': counters.get('incomplete', 0), 'live': live, 'weight': weight}


class TelemetryMotion:
    """Live game telemetry: a :class:`TelemetryReceiver` polled once per period at ``time``.

    The receiver counts and drops malformed and foreign datagrams and fades
    to neutral (and back) when the stream stops (or resumes).
    """

    def __init__(self, receiver):
        self.receiver = receiver
        self.time = None

    def motion(self, time):
        """Read the datagrams that arrived and return the (faded) motion to cue."""
        self.time = time
        return self.receiver.poll(time)

    def status(self, time):
        """Counters, whether the stream is live, the fade weight."""
        receiver = self.receiver
        live, state, decoder_values = (receiver.status(self.time) if self.time is not None
                                       else (False, 'not live', {}))
        name = receiver.decoder.name
        message = f'{name} telemetry on {receiver.address}:{receiver.port} {state}'
        return live, message, {'telemetry': name, 'address': receiver.address,
                               'port': receiver.port, **decoder_values,
                               **_stream_values(receiver.counters, live, receiver.weight)}

    def close(self):
        """Close the socket."""
        self.receiver.close()


class TelemetryReplay(TelemetryMotion):
    """A recorded stream played through the receiver's own loopback socket, in source time.

    Parameters
    ----------
    receiver : TelemetryReceiver
        Bound to a loopback address (port 0 is fine).
    datagrams : list of (float, bytes)
        Capture time from the first datagram [s] and payload, in order.

    Notes
    -----
    Deterministic by construction: at each period the datagrams due by
    ``time`` are sent to the receiver's socket and the receiver is polled
    (at the same ``time``, so its fade does not move) until its
    ``received`` counter has seen all of them; only then is the motion of
    that period returned. Which datagrams a period sees therefore depends
    on the capture and the period alone, never on scheduling, and the
    datagrams take the live path: the socket, the decoder, the counters
    (malformed and foreign ones in the capture are dropped and counted),
    the staleness and fade. A datagram not back within
    :data:`REPLAY_SYNC_TIMEOUT` of wall time is counted as ``unconfirmed``.
    """

    def __init__(self, receiver, datagrams, sync_timeout=REPLAY_SYNC_TIMEOUT):
        super().__init__(receiver)
        self.datagrams = list(datagrams)
        self.sync_timeout = float(sync_timeout)
        self.sent = 0
        self.unconfirmed = 0
        self._baseline = receiver.received
        family = socket.AF_INET6 if ':' in receiver.address else socket.AF_INET
        self._sender = socket.socket(family, socket.SOCK_DGRAM)

    def motion(self, time):
        """Send what is due by ``time`` [s], wait until the receiver has it, poll."""
        self.time = time
        target = (self.receiver.address, self.receiver.port)
        while self.sent < len(self.datagrams) and self.datagrams[self.sent][0] <= time + 1e-9:
            self._sender.sendto(self.datagrams[self.sent][1], target)
            self.sent += 1
        wanted = self._baseline + self.sent - self.unconfirmed
        motion = self.receiver.poll(time)
        deadline = wall_time.monotonic() + self.sync_timeout
        while self.receiver.received < wanted:
            if wall_time.monotonic() > deadline:
                self.unconfirmed += wanted - self.receiver.received
                break
            wall_time.sleep(50e-6)
            motion = self.receiver.poll(time)       # same time: the fade does not move
        return motion

    def status(self, time):
        """The receiver's status plus the replay's progress."""
        live, message, values = super().status(time)
        values.update({'replay_sent': self.sent, 'replay_total': len(self.datagrams),
                       'replay_unconfirmed': self.unconfirmed})
        return live, 'replay: ' + message, values

    def close(self):
        """Close both sockets."""
        self._sender.close()
        super().close()


class TopicMotion:
    """Vehicle motion from a topic (``sensor_msgs/Imu``), faded to neutral when it goes stale.

    Parameters
    ----------
    fade_time : float
        The output moves from neutral to the latest sample (and back) over
        this time [s], at most ``elapsed / fade_time`` of the way per call.
    stale_after : float
        Without a sample for this long the topic counts as stopped [s].
    gravity : float
        Neutral specific force ``[0, 0, gravity]`` [m/s^2].

    Notes
    -----
    The same rule as :class:`TelemetryReceiver`: output ``neutral + weight
    (latest - neutral)``, ``weight`` continuous, so neither a topic that
    starts nor one that stops makes a jump.
    """

    def __init__(self, fade_time=0.5, stale_after=0.2, gravity=9.81):
        if not fade_time > 0.0 or not stale_after > 0.0:
            raise ValueError('fade_time and stale_after must be > 0')
        self.fade_time = float(fade_time)
        self.stale_after = float(stale_after)
        self.neutral = neutral_motion(gravity)
        self.latest = self.neutral
        self.last_valid_time = None
        self.last_call_time = None
        self.weight = 0.0
        self.accepted = 0
        self.dropped = 0

    def update(self, motion, time):
        """A valid sample, vehicle frame, received at ``time`` [s] (the source's time line)."""
        self.latest = VehicleMotion(np.asarray(motion.specific_force, dtype=float).copy(),
                                    np.asarray(motion.angular_velocity, dtype=float).copy())
        self.last_valid_time = time
        self.accepted += 1

    def reject(self):
        """Count a sample that was not usable (non-finite, malformed)."""
        self.dropped += 1

    def live(self, time):
        """Whether a sample arrived within ``stale_after`` of ``time``."""
        return self.last_valid_time is not None and time - self.last_valid_time <= self.stale_after

    def motion(self, time):
        """The latest sample blended with neutral by the fade weight."""
        elapsed = 0.0 if self.last_call_time is None else max(0.0, time - self.last_call_time)
        self.last_call_time = time
        target = 1.0 if self.live(time) else 0.0
        step = elapsed / self.fade_time
        self.weight = float(np.clip(target, self.weight - step, self.weight + step))
        latest, neutral = self.latest, self.neutral
        return VehicleMotion(
            neutral.specific_force + self.weight * (latest.specific_force
                                                    - neutral.specific_force),
            neutral.angular_velocity + self.weight * (latest.angular_velocity
                                                      - neutral.angular_velocity))

    def status(self, time):
        """Counters, whether the topic is live, the fade weight."""
        live = self.live(time)
        counters = {'accepted': self.accepted, 'dropped': self.dropped,
                    'received': self.accepted + self.dropped, 'truncated': 0,
                    'malformed': self.dropped, 'foreign': 0}
        return live, f'vehicle IMU topic {"live" if live else "not live"}', \
            _stream_values(counters, live, self.weight)

    def close(self):
        """Nothing to release."""


# -- selection -------------------------------------------------------------------------------

def check_telemetry_address(address, allow_non_loopback):
    """Raise SourceError unless ``address`` is an IP address, loopback or explicitly allowed."""
    try:
        parsed = ipaddress.ip_address(address)
    except ValueError as error:
        raise SourceError('telemetry_address', f'{address!r} is not an IP address') from error
    if not parsed.is_loopback and not allow_non_loopback:
        raise SourceError('telemetry_address', f'{address} is not a loopback address; set '
                          'telemetry_allow_non_loopback to listen on a network interface')


def make_washout(platform, rate, settings):
    """The cueing of ``settings.cueing_preset`` (from ``cueing_file``) at ``rate`` [Hz].

    A washout preset gives a :class:`ClassicalWashout`, an MPC preset
    (``cueing.mpc_presets``) a :class:`MpcCueing` (live: reference held).
    """
    setting = 'cueing_file' if settings.cueing_file else 'cueing_preset'
    try:
        if settings.cueing_preset in mpc_preset_names(settings.cueing_file or None):
            configs = load_mpc_config(settings.cueing_file or None, settings.cueing_preset)
            return MpcCueing(platform, *configs, 1.0 / rate)
        config = load_cueing_config(settings.cueing_file or None, settings.cueing_preset)
        return ClassicalWashout(platform, config, 1.0 / rate)
    except ConfigError as error:
        raise SourceError(setting, str(error)) from error


def make_source(settings, platform, rate):
    """The reference source that ``settings`` select.

    Parameters
    ----------
    settings : SourceSettings
    platform : parallel_platform.model.PlatformModel
        Its home pose centres the profiles and the washout.
    rate : float
        Sample rate [Hz] (the reference rate, the washout's step): one
        :meth:`ReferenceSource.reference` call per period.

    Returns
    -------
    ReferenceSource

    Raises
    ------
    SourceError
        Naming the setting: unknown source, profile or decoder, a scenario
        or cueing file that does not load, a non-loopback address not
        allowed, an unreadable capture.
    OSError
        If the telemetry port cannot be bound.
    """
    if settings.source not in SOURCES:
        raise SourceError('source', f'{settings.source!r} is not one of {", ".join(SOURCES)}')
    if settings.source == 'profile':
        if settings.profile not in PROFILES:
            raise SourceError('profile', f'{settings.profile!r} is not one of '
                              f'{", ".join(PROFILES)}')
        return ProfileSource(make_profile(settings.profile, platform.home_position, rate,
                                          np.asarray(settings.sine_amplitude, dtype=float),
                                          settings.sine_frequency_hz))
    if settings.source == 'scenario':
        try:
            scenario = resolve_scenario(settings.scenario)
        except ConfigError as error:
            raise SourceError('scenario', str(error)) from error
        return WashoutSource('scenario', ScenarioMotion(scenario),
                             make_washout(platform, rate, settings))
    washout = make_washout(platform, rate, settings)
    if not settings.telemetry_fade_time_s > 0.0:
        raise SourceError('telemetry_fade_time_s', 'must be > 0')
    if not settings.telemetry_stale_after_s > 0.0:
        raise SourceError('telemetry_stale_after_s', 'must be > 0')
    if settings.source == 'vehicle_imu':
        return WashoutSource('vehicle_imu', TopicMotion(settings.telemetry_fade_time_s,
                                                        settings.telemetry_stale_after_s,
                                                        washout.gravity), washout)
    if settings.telemetry not in TELEMETRY_DECODERS:
        raise SourceError('telemetry', f'{settings.telemetry!r} is not one of '
                          f'{", ".join(TELEMETRY_DECODERS)}')
    check_telemetry_address(settings.telemetry_address, settings.telemetry_allow_non_loopback)
    decoder = make_decoder(settings.telemetry)
    port = decoder.default_port if settings.telemetry_port < 0 else settings.telemetry_port
    datagrams = None
    if settings.telemetry_replay_file:
        # The capture's datagrams to the game's port (0: to any port) are played to a free
        # port of the receiver, so that a replay never meets a running game or another replay.
        try:
            datagrams = read_pcap(settings.telemetry_replay_file, port or None)
        except ValueError as error:
            raise SourceError('telemetry_replay_file', str(error)) from error
        if not ipaddress.ip_address(settings.telemetry_address).is_loopback:
            raise SourceError('telemetry_address', 'a replay plays on a loopback address only')
        port = 0
    receiver = TelemetryReceiver(decoder, address=settings.telemetry_address, port=port,
                                 fade_time=settings.telemetry_fade_time_s,
                                 stale_after=settings.telemetry_stale_after_s,
                                 allow_non_loopback=settings.telemetry_allow_non_loopback,
                                 gravity=washout.gravity)
    motion = (TelemetryMotion(receiver) if datagrams is None
              else TelemetryReplay(receiver, datagrams))
    return WashoutSource('udp', motion, washout)
