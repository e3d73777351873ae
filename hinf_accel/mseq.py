"""Maximum-length sequences (M-sequences) for identification experiments."""

import numpy as np

#: Exponents of a primitive polynomial ``1 + sum(x**t for t in taps)`` over
#: GF(2) for each register order (Xilinx XAPP052 / Ljung's table).  The
#: sequence ``a[k] = XOR(a[k - t] for t in taps)`` then has period
#: ``2**order - 1`` for every non-zero initial state.
PRIMITIVE_TAPS = {
    2: (2, 1),
    3: (3, 2),
    4: (4, 3),
    5: (5, 3),
    6: (6, 5),
    7: (7, 6),
    8: (8, 6, 5, 4),
    9: (9, 5),
    10: (10, 7),
    11: (11, 9),
    12: (12, 11, 10, 4),
    13: (13, 12, 11, 8),
    14: (14, 13, 12, 2),
    15: (15, 14),
    16: (16, 15, 13, 4),
    17: (17, 14),
    18: (18, 11),
    19: (19, 18, 17, 14),
    20: (20, 17),
}


def maximum_length_bits(order, initial_state=None):
    """One period of the binary maximum-length sequence of a given order.

    Parameters
    ----------
    order : int
        Register length ``n``, 2 <= n <= 20.  The period is ``2**n - 1``.
    initial_state : int, optional
        Non-zero register contents (``n`` bits); all ones by default.  A
        different state gives a cyclic shift of the same sequence.

    Returns
    -------
    bits : ndarray of uint8, shape (2**order - 1,)
        The sequence, values 0 and 1; it holds ``2**(n-1)`` ones and
        ``2**(n-1) - 1`` zeros.

    Raises
    ------
    ValueError
        If the order has no tap table entry or the initial state is zero or
        too wide.

    Examples
    --------
    >>> maximum_length_bits(3).tolist()
    [1, 1, 1, 0, 0, 1, 0]
    """
    if order not in PRIMITIVE_TAPS:
        raise ValueError(f'order must be in 2..20, got {order!r}')
    if initial_state is None:
        initial_state = (1 << order) - 1
    initial_state = int(initial_state)
    if not 0 < initial_state < (1 << order):
        raise ValueError(f'initial_state must be a non-zero {order}-bit integer, '
                         f'got {initial_state!r}')
    taps = PRIMITIVE_TAPS[order]
    period = (1 << order) - 1
    # Fibonacci register: bit i of ``state`` holds a[k - 1 - i], so that the
    # newest bit is the LSB and a[k - t] is bit t - 1.
    state = initial_state
    mask = (1 << order) - 1
    tap_mask = 0
    for tap in taps:
        tap_mask |= 1 << (tap - 1)
    bits = np.empty(period, dtype=np.uint8)
    for k in range(period):
        # Output the oldest bit a[k - n]; the recurrence makes the output
        # sequence itself satisfy a[k] = XOR a[k - t].
        bits[k] = (state >> (order - 1)) & 1
        new_bit = (state & tap_mask).bit_count() & 1
        state = ((state << 1) | new_bit) & mask
    return bits


def maximum_length_sequence(order, amplitude=1.0, hold_samples=1, periods=1,
                            initial_state=None):
    """Two-level M-sequence signal, each chip held for some samples.

    Parameters
    ----------
    order : int
        Register length ``n``, 2 <= n <= 20; the sequence period is
        ``N = 2**n - 1`` chips.
    amplitude : float, optional
        Output levels are ``+amplitude`` (bit 1) and ``-amplitude`` (bit 0),
        in the units of the signal (e.g. m/s^2 for a reference acceleration).
    hold_samples : int, optional
        Number of samples each chip is held (clock period of the register in
        samples).  The power spectrum then has its first null at
        ``1 / (hold_samples * dt)`` Hz.
    periods : int, optional
        Number of full periods to concatenate.
    initial_state : int, optional
        Register seed, see `maximum_length_bits`.

    Returns
    -------
    signal : ndarray of float, shape (periods * N * hold_samples,)
        The excitation signal.

    See Also
    --------
    periodic_autocorrelation

    Examples
    --------
    >>> maximum_length_sequence(2, amplitude=0.5, hold_samples=2).tolist()
    [0.5, 0.5, 0.5, 0.5, -0.5, -0.5]
    """
    hold_samples = int(hold_samples)
    periods = int(periods)
    if hold_samples < 1 or periods < 1:
        raise ValueError('hold_samples and periods must be positive integers')
    levels = np.where(maximum_length_bits(order, initial_state) == 1, 1.0, -1.0)
    signal = float(amplitude) * np.repeat(levels, hold_samples)
    return np.tile(signal, periods)


def default_order(n_samples, hold_samples=1):
    """Smallest register order (>= 6) whose period is at least a quarter record.

    Parameters
    ----------
    n_samples : int
        Record length in samples.
    hold_samples : int, optional
        Samples per chip.

    Returns
    -------
    int
        Order in 6..20.
    """
    order = 6
    while order < 20 and ((1 << order) - 1) * hold_samples * 4 < n_samples:
        order += 1
    return order


def excitation(n_samples, amplitude=1.0, hold_samples=1, order=None, initial_state=None):
    """M-sequence excitation of a given length.

    Parameters
    ----------
    n_samples : int
        Length of the returned signal in samples.
    amplitude : float, optional
        Signal levels are +-amplitude (signal units, e.g. m/s^2).
    hold_samples : int, optional
        Samples per chip, see `maximum_length_sequence`.
    order : int, optional
        Register length.  By default the smallest order whose period
        (``(2**n - 1) * hold_samples`` samples) is at least
        ``n_samples / 4``, so that the record holds a few whole periods for
        averaging, but at least 6.
    initial_state : int, optional
        Register seed.

    Returns
    -------
    signal : ndarray of float, shape (n_samples,)
        Whole periods repeated and the last one truncated.
    """
    n_samples = int(n_samples)
    if order is None:
        order = default_order(n_samples, hold_samples)
    one_period = maximum_length_sequence(order, amplitude, hold_samples, 1, initial_state)
    repeats = -(-n_samples // one_period.size)
    return np.tile(one_period, repeats)[:n_samples]


def periodic_autocorrelation(signal):
    """Periodic (circular) autocorrelation of one period of a signal.

    Parameters
    ----------
    signal : array_like, shape (N,)
        One period of the signal.

    Returns
    -------
    correlation : ndarray of float, shape (N,)
        ``R[k] = sum_i x[i] * x[(i + k) mod N]``.  For a +-1 M-sequence,
        ``R[0] = N`` and ``R[k] = -1`` for ``k != 0``.  Integer-valued input
        gives integer-valued output exactly (the FFT result is rounded).

    Examples
    --------
    >>> periodic_autocorrelation(maximum_length_sequence(3)).tolist()
    [7.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0]
    """
    x = np.asarray(signal, dtype=float)
    spectrum = np.fft.rfft(x)
    correlation = np.fft.irfft(np.abs(spectrum) ** 2, n=x.size)
    if np.all(x == np.round(x)):
        correlation = np.round(correlation)
    return correlation + 0.0
