"""rosbag2 recordings with the pure-Python ``rosbags`` library: write CDR messages, read them.

A bag written here (MCAP storage by default, rosbag2 format version 9, the
message definitions of ROS 2 Jazzy embedded) plays back with ``ros2 bag play``
on a full ROS install and opens in Foxglove and PlotJuggler; no ROS is needed
to write or read it.
"""

from pathlib import Path
import threading

import numpy as np

#: Storage plugins by the name ``ros2 bag`` gives them.
STORAGES = ('mcap', 'sqlite3')


class BagError(ValueError):
    """A bag cannot be written or read; the message names the file and the reason."""


def _typestore():
    from rosbags.typesys import get_typestore, Stores
    return get_typestore(Stores.ROS2_JAZZY)


class BagWriter:
    """A rosbag2 bag being written: topics, then serialized messages, then `close`.

    Parameters
    ----------
    path : str or os.PathLike
        The bag's folder; it must not exist yet.
    storage : {'mcap', 'sqlite3'}
        Storage plugin.

    Raises
    ------
    BagError
        If the folder exists or the storage is unknown.

    Notes
    -----
    `write` may be called from several threads (one lock); messages are
    CDR as a subscription with ``raw=True`` receives them.
    """

    def __init__(self, path, storage='mcap'):
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        if storage not in STORAGES:
            raise BagError(f'bag storage must be one of {", ".join(STORAGES)}, got {storage!r}')
        self.path = Path(path)
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        try:
            self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=plugin)
            self._writer.open()
        except (WriterError, OSError) as error:
            raise BagError(f'bag {self.path}: {error}') from error
        self._typestore = _typestore()
        self._connections = {}
        self._lock = threading.Lock()
        self.counts = {}

    def add_topic(self, topic, msgtype):
        """Declare a topic of type ``msgtype`` (e.g. ``geometry_msgs/msg/AccelStamped``)."""
        with self._lock:
            if topic not in self._connections:
                self._connections[topic] = self._writer.add_connection(
                    topic, msgtype, typestore=self._typestore)
                self.counts[topic] = 0

    def write(self, topic, timestamp, data):
        """Append one serialized message received at ``timestamp`` [ns]."""
        with self._lock:
            if self._writer is None:
                return
            self._writer.write(self._connections[topic], int(timestamp), bytes(data))
            self.counts[topic] += 1

    def close(self):
        """Finish the bag (its metadata.yaml); later writes are dropped."""
        with self._lock:
            if self._writer is not None:
                self._writer.close()
                self._writer = None


def read_bag(path, topics=None):
    """Every message of a bag, deserialized, in bag order.

    Parameters
    ----------
    path : str or os.PathLike
        The bag's folder.
    topics : collection of str, optional
        Only these topics.

    Yields
    ------
    tuple of (str, str, int, object)
        Topic, message type, record time [ns] and the message (a ``rosbags``
        dataclass with the ROS field names).

    Raises
    ------
    BagError
        If the bag cannot be opened.
    """
    from rosbags.rosbag2 import Reader, ReaderError
    typestore = _typestore()
    try:
        reader = Reader(Path(path))
        reader.open()
    except (ReaderError, OSError) as error:
        raise BagError(f'bag {path}: {error}') from error
    try:
        connections = [connection for connection in reader.connections
                       if topics is None or connection.topic in topics]
        for connection, timestamp, data in reader.messages(connections):
            yield (connection.topic, connection.msgtype, timestamp,
                   typestore.deserialize_cdr(data, connection.msgtype))
    finally:
        reader.close()


def stamp_ns(header):
    """A header stamp in ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def accel_series(path, topic):
    """The AccelStamped messages of one topic as stamps and ``[dv/dt, dw/dt]`` rows.

    Returns
    -------
    tuple of numpy.ndarray
        Header stamps [ns], shape (n,), and values, shape (n, 6), in bag order.
    """
    stamps, values = [], []
    for _, _, _, message in read_bag(path, {topic}):
        accel = message.accel
        stamps.append(stamp_ns(message.header))
        values.append([accel.linear.x, accel.linear.y, accel.linear.z,
                       accel.angular.x, accel.angular.y, accel.angular.z])
    return np.asarray(stamps, dtype=np.int64), np.asarray(values, dtype=float).reshape(-1, 6)


#: The identification record of a bag: the dynamic controller's acceleration reference
#: (the compensator's command, the reference itself when it is off or passes through) and
#: the measured acceleration.
COMMAND_TOPIC = '/platform/accel_command'
MEASURED_TOPIC = '/platform/measured_accel'


def identification_log(path):
    """A bag of an identification run as a `hinf_accel.design_logs.LogRecord`.

    Row ``k`` pairs the command stamped ``t_k`` with the measurement of
    ``t_k-1``, the one the compensator had when it computed that command
    (README, "One period of the graph"), as the offline plant records them.
    A row whose command excites exactly one axis belongs to that axis,
    others to none (-1).

    Parameters
    ----------
    path : str or os.PathLike
        The bag's folder.

    Returns
    -------
    hinf_accel.design_logs.LogRecord

    Raises
    ------
    BagError
        If the bag lacks either topic or its commands are not one period apart.
    """
    import hashlib

    from hinf_accel.design_logs import LogRecord

    command_stamps, commands = accel_series(path, COMMAND_TOPIC)
    measured_stamps, measured = accel_series(path, MEASURED_TOPIC)
    if len(command_stamps) < 3 or len(measured_stamps) < 3:
        raise BagError(f'bag {path}: needs {COMMAND_TOPIC} and {MEASURED_TOPIC}')
    steps = np.diff(command_stamps)
    period = int(np.median(steps))
    if period <= 0 or np.any(steps != period):
        raise BagError(f'bag {path}: {COMMAND_TOPIC} is not one message per period')
    by_stamp = {int(stamp): row for row, stamp in enumerate(measured_stamps)}
    rows = [(index, by_stamp[int(stamp) - period])
            for index, stamp in enumerate(command_stamps) if int(stamp) - period in by_stamp]
    if len(rows) < 3:
        raise BagError(f'bag {path}: no command has the measurement of the period before it')
    command_rows, measured_rows = map(list, zip(*rows))
    reference = commands[command_rows]
    active = reference != 0.0
    axis = np.where(active.sum(axis=1) == 1, np.argmax(active, axis=1), -1)
    digest = hashlib.sha256()
    for file in sorted(Path(path).iterdir()):
        digest.update(file.read_bytes())
    time = (command_stamps[command_rows] - command_stamps[command_rows[0]]) * 1e-9
    return LogRecord(time=time, reference=reference, measured=measured[measured_rows],
                     axis=axis, dt=period * 1e-9, sha256=digest.hexdigest())
