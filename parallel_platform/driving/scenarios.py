"""Driving scenarios: vehicle specific force and angular velocity over time, CSV or YAML."""

from dataclasses import dataclass
import math
from pathlib import Path

import numpy as np
import yaml

from parallel_platform.config import ConfigError, default_config_dir
from parallel_platform.driving.motion import STANDARD_GRAVITY, VehicleMotion

#: Column names of a scenario CSV file (header row required), in order.
CSV_COLUMNS = ('time', 'specific_force_x', 'specific_force_y', 'specific_force_z',
               'angular_velocity_x', 'angular_velocity_y', 'angular_velocity_z')
#: Interpolation between samples: straight lines, or each sample held until the next.
INTERPOLATIONS = ('linear', 'previous')
#: Names of the built-in scenarios under ``config/scenarios/``.
BUILT_IN = ('accelerate', 'brake', 'lane_change', 'slalom', 'kerb_strike')


class ScenarioError(ConfigError):
    """A scenario file is malformed; the message names the file, row and field."""


@dataclass(frozen=True)
class Scenario:
    """Vehicle motion over time, vehicle frame (x forward, y left, z up).

    Attributes
    ----------
    name : str
    description : str
    time : numpy.ndarray, shape (n,)
        Strictly increasing sample instants [s].
    specific_force : numpy.ndarray, shape (n, 3)
        Vehicle specific force [m/s^2] (``[0, 0, 9.81]`` at rest).
    angular_velocity : numpy.ndarray, shape (n, 3)
        Vehicle angular velocity [rad/s].
    interpolation : str
        ``linear`` or ``previous`` (zero-order hold).
    """

    name: str
    description: str
    time: np.ndarray
    specific_force: np.ndarray
    angular_velocity: np.ndarray
    interpolation: str = 'linear'

    @property
    def duration(self):
        """Time of the last sample [s]."""
        return float(self.time[-1])

    def sample(self, time):
        """Vehicle motion at ``time`` [s]; the first or last sample outside the record.

        Returns
        -------
        parallel_platform.driving.motion.VehicleMotion
        """
        values = self._interpolate(np.array([float(time)]))[0]
        return VehicleMotion(values[:3].copy(), values[3:].copy())

    def resample(self, period, duration=None):
        """Samples every ``period`` from 0 to ``duration`` (the scenario's by default).

        Returns
        -------
        time : numpy.ndarray, shape (m,)
        specific_force, angular_velocity : numpy.ndarray, shape (m, 3)
        """
        duration = self.duration if duration is None else float(duration)
        times = np.arange(int(math.floor(duration / period + 1e-9)) + 1) * period
        values = self._interpolate(times)
        return times, values[:, :3], values[:, 3:]

    def _interpolate(self, times):
        table = np.hstack([self.specific_force, self.angular_velocity])
        if self.interpolation == 'previous':
            index = np.clip(np.searchsorted(self.time, times, side='right') - 1, 0,
                            len(self.time) - 1)
            return table[index]
        return np.column_stack([np.interp(times, self.time, table[:, column])
                                for column in range(6)])


def scenario_from_rows(rows, name, description='', interpolation='linear', source='scenario'):
    """Validate ``(time, f_x, f_y, f_z, w_x, w_y, w_z)`` rows into a :class:`Scenario`.

    Raises
    ------
    ScenarioError
        Naming ``source``, the row and the problem: not seven finite numbers,
        time not strictly increasing or negative, fewer than two rows.
    """
    if interpolation not in INTERPOLATIONS:
        raise ScenarioError(f'{source}: interpolation: expected one of '
                            f'{", ".join(INTERPOLATIONS)}, got {interpolation!r}')
    if not isinstance(rows, (list, tuple)) or len(rows) < 2:
        raise ScenarioError(f'{source}: samples: expected a list of at least two rows')
    table = np.empty((len(rows), 7))
    for index, row in enumerate(rows):
        if not isinstance(row, (list, tuple)) or len(row) != 7:
            raise ScenarioError(f'{source}: samples[{index}]: expected 7 numbers (time, '
                                f'specific force x y z, angular velocity x y z), got {row!r:.80}')
        for column, value in enumerate(row):
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ScenarioError(f'{source}: samples[{index}].{CSV_COLUMNS[column]}: '
                                    f'expected a finite number, got {value!r}')
            table[index, column] = value
    if table[0, 0] < 0.0:
        raise ScenarioError(f'{source}: samples[0].time: must be >= 0, got {table[0, 0]}')
    steps = np.diff(table[:, 0])
    if np.any(steps <= 0.0):
        index = int(np.argmax(steps <= 0.0)) + 1
        raise ScenarioError(f'{source}: samples[{index}].time: must be greater than the '
                            f'previous time {table[index - 1, 0]}, got {table[index, 0]}')
    return Scenario(name=name, description=description, time=table[:, 0].copy(),
                    specific_force=table[:, 1:4].copy(), angular_velocity=table[:, 4:7].copy(),
                    interpolation=interpolation)


def _load_yaml(path, text):
    try:
        document = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ScenarioError(f'{path}: not valid YAML: {error}') from error
    if not isinstance(document, dict) or not isinstance(document.get('scenario'), dict):
        raise ScenarioError(f'{path}: expected a top-level mapping "scenario"')
    node = document['scenario']
    known = ('name', 'description', 'interpolation', 'samples')
    for key in node:
        if key not in known:
            raise ScenarioError(f'{path}: scenario.{key}: unknown key (expected one of '
                                f'{", ".join(known)})')
    name = node.get('name', path.stem)
    description = node.get('description', '')
    if not isinstance(name, str) or not isinstance(description, str):
        raise ScenarioError(f'{path}: scenario.name and scenario.description must be text')
    return scenario_from_rows(node.get('samples'), name, description,
                              node.get('interpolation', 'linear'), f'{path}: scenario')


def _load_csv(path, text):
    lines = [line.strip() for line in text.splitlines()]
    lines = [(number, line) for number, line in enumerate(lines, start=1)
             if line and not line.startswith('#')]
    if not lines:
        raise ScenarioError(f'{path}: empty scenario file')
    header = tuple(cell.strip() for cell in lines[0][1].split(','))
    if header != CSV_COLUMNS:
        raise ScenarioError(f'{path}: line {lines[0][0]}: expected the header '
                            f'{",".join(CSV_COLUMNS)}, got {lines[0][1]!r:.120}')
    rows = []
    for number, line in lines[1:]:
        cells = [cell.strip() for cell in line.split(',')]
        if len(cells) != len(CSV_COLUMNS):
            raise ScenarioError(f'{path}: line {number}: expected {len(CSV_COLUMNS)} values, '
                                f'got {len(cells)}')
        try:
            rows.append([float(cell) for cell in cells])
        except ValueError as error:
            raise ScenarioError(f'{path}: line {number}: {error}') from error
    return scenario_from_rows(rows, path.stem, '', 'linear', str(path))


def load_scenario(path):
    """Load a scenario from a ``.yaml``/``.yml`` or ``.csv`` file.

    YAML: ``scenario: {name, description, interpolation, samples: [[t, f_x,
    f_y, f_z, w_x, w_y, w_z], ...]}``. CSV: the header :data:`CSV_COLUMNS`,
    then one row per sample (``#`` comment lines allowed). Units s, m/s^2,
    rad/s; vehicle frame x forward, y left, z up.

    Raises
    ------
    ScenarioError
        If the file cannot be read or a field is malformed (file, row, field named).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise ScenarioError(f'{path}: cannot read scenario file: {error}') from error
    if path.suffix.lower() == '.csv':
        return _load_csv(path, text)
    if path.suffix.lower() in ('.yaml', '.yml'):
        return _load_yaml(path, text)
    raise ScenarioError(f'{path}: unknown scenario file type (expected .yaml, .yml or .csv)')


def built_in_scenario_path(name):
    """Path of a built-in scenario file."""
    if name not in BUILT_IN:
        raise ScenarioError(f'no built-in scenario {name!r} (have {", ".join(BUILT_IN)})')
    return Path(default_config_dir()) / 'scenarios' / f'{name}.yaml'


def load_built_in(name):
    """Load a built-in scenario by name (see :data:`BUILT_IN`)."""
    return load_scenario(built_in_scenario_path(name))


def resolve_scenario(name_or_path):
    """A built-in scenario by name, else a scenario file by path."""
    if name_or_path in BUILT_IN:
        return load_built_in(name_or_path)
    return load_scenario(name_or_path)


def at_rest(gravity=STANDARD_GRAVITY):
    """Specific force of the vehicle at rest, ``[0, 0, g]`` [m/s^2]."""
    return np.array([0.0, 0.0, gravity])
