"""Configuration files: reading them, the config folder, typed field readers naming each field."""

import math
from pathlib import Path

import numpy as np
import yaml


class ConfigError(ValueError):
    """A configuration file is malformed; the message names the offending field."""


def read_config_document(path, what):
    """The parsed YAML document of a configuration file.

    Raises
    ------
    ConfigError
        ``"<path>: cannot read <what> file: <reason>"`` if it cannot be read or parsed.
    """
    path = Path(path)
    try:
        return yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ConfigError(f'{path}: cannot read {what} file: {error}') from error


def load_config_file(path, what, from_dict, *arguments, **options):
    """Read a configuration file and build its configuration: one loader for every file.

    Parameters
    ----------
    path : str or os.PathLike
    what : str
        What the file holds, for the error message (``"cannot read <what> file"``).
    from_dict : callable
        ``from_dict(document, *arguments, source=str(path), **options)``, e.g.
        `parallel_platform.model.platform_from_dict`.

    Raises
    ------
    ConfigError
        If the file cannot be read or parsed, or (from ``from_dict``) a field is
        invalid; the message starts with the path.
    """
    path = Path(path)
    return from_dict(read_config_document(path, what), *arguments, source=str(path), **options)


def default_config_dir():
    """Return the ``config/`` folder: installed share folder, else the source tree."""
    try:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory('parallel_platform')) / 'config'
        if share.is_dir():
            return share
    except Exception:  # noqa: BLE001 - not installed through colcon: use the source tree
        pass
    return Path(__file__).resolve().parent.parent / 'config'


class _Required:
    def __repr__(self):
        return '<required>'


REQUIRED = _Required()


def _is_number(value):
    return (not isinstance(value, bool) and isinstance(value, (int, float))
            and math.isfinite(value))


class FieldReader:
    """Read typed values out of one YAML mapping, naming the field on every error.

    Every reader takes a ``default``; without one the key is required.

    Parameters
    ----------
    mapping : dict
        The parsed mapping.
    field : str
        Dotted path of the mapping, e.g. ``simulator.friction``; error
        messages start with ``field.key``.

    Raises
    ------
    parallel_platform.config.ConfigError
        From every reader, with the field's dotted name first.

    Examples
    --------
    >>> reader = FieldReader({'rate': 2000}, 'simulator')
    >>> reader.number('rate', strictly_positive=True)
    2000.0
    >>> reader.number('period')
    Traceback (most recent call last):
    ...
    parallel_platform.config.ConfigError: simulator.period: missing
    """

    def __init__(self, mapping, field):
        if not isinstance(mapping, dict):
            raise ConfigError(f'{field}: expected a mapping, got {mapping!r:.80}')
        self.mapping = mapping
        self.field = field

    def name(self, key):
        """The dotted name of ``key`` in this mapping."""
        return f'{self.field}.{key}'

    def section(self, key):
        """A :class:`FieldReader` for the sub-mapping ``key`` (must be present)."""
        return FieldReader(self._value(key, REQUIRED), self.name(key))

    def reject_unknown(self, known):
        """Raise on keys outside ``known``: a misspelt key must not be silently ignored."""
        for key in self.mapping:
            if key not in known:
                raise ConfigError(f'{self.name(key)}: unknown key (expected one of '
                                  f'{", ".join(sorted(known))})')

    def _value(self, key, default):
        if key in self.mapping:
            return self.mapping[key]
        if default is REQUIRED:
            raise ConfigError(f'{self.name(key)}: missing')
        return default

    def flag(self, key, default=REQUIRED):
        """A boolean (``true``/``false``)."""
        value = self._value(key, default)
        if not isinstance(value, bool):
            raise ConfigError(f'{self.name(key)}: expected true or false, got {value!r}')
        return value

    def number(self, key, default=REQUIRED, minimum=None, maximum=None,
               strictly_positive=False, optional=False):
        """A finite float; YAML ``null`` (None) is accepted only when ``optional``."""
        value = self._value(key, default)
        if value is None and optional:
            return None
        if not _is_number(value):
            raise ConfigError(f'{self.name(key)}: expected a finite number, got {value!r}')
        value = float(value)
        if strictly_positive and value <= 0.0:
            raise ConfigError(f'{self.name(key)}: must be > 0, got {value!r}')
        if minimum is not None and value < minimum:
            raise ConfigError(f'{self.name(key)}: must be >= {minimum}, got {value!r}')
        if maximum is not None and value > maximum:
            raise ConfigError(f'{self.name(key)}: must be <= {maximum}, got {value!r}')
        return value

    def integer(self, key, default=REQUIRED, minimum=None):
        """An int (a float with an integral value is accepted)."""
        value = self._value(key, default)
        if not _is_number(value) or not float(value).is_integer():
            raise ConfigError(f'{self.name(key)}: expected an integer, got {value!r}')
        value = int(value)
        if minimum is not None and value < minimum:
            raise ConfigError(f'{self.name(key)}: must be >= {minimum}, got {value!r}')
        return value

    def vector(self, key, length, default=REQUIRED, minimum=None):
        """A list of ``length`` finite numbers, as a float array."""
        value = self._value(key, default)
        name = self.name(key)
        if not isinstance(value, (list, tuple)) or len(value) != length:
            raise ConfigError(f'{name}: expected a list of {length} numbers, got {value!r}')
        for index, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float)):
                raise ConfigError(f'{name}[{index}]: expected a number, got {item!r}')
            if not math.isfinite(item):
                raise ConfigError(f'{name}[{index}]: must be finite, got {item!r}')
            if minimum is not None and item < minimum:
                raise ConfigError(f'{name}[{index}]: must be >= {minimum}, got {item!r}')
        return np.array(value, dtype=float)

    def number_or_vector(self, key, length, default=REQUIRED, strictly_positive=False):
        """One number broadcast to ``length`` values, or a list of ``length`` numbers."""
        value = self._value(key, default)
        if isinstance(value, (list, tuple)):
            result = self.vector(key, length, default)
            if strictly_positive and np.any(result <= 0.0):
                raise ConfigError(f'{self.name(key)}: every entry must be > 0, got {value!r}')
            return result
        return np.full(length, self.number(key, default, strictly_positive=strictly_positive))

    def choice(self, key, choices, default=REQUIRED):
        """One of the strings in ``choices``."""
        value = self._value(key, default)
        if value not in choices:
            raise ConfigError(f'{self.name(key)}: expected one of {", ".join(choices)}, '
                              f'got {value!r}')
        return value
