"""Tests of the M-sequence generator."""

import numpy as np
import pytest

from hinf_accel import mseq


@pytest.mark.parametrize('order', [2, 3, 5, 7, 9, 10, 12])
def test_two_level_periodic_autocorrelation(order):
    signal = mseq.maximum_length_sequence(order)
    period = 2 ** order - 1
    assert signal.size == period
    correlation = mseq.periodic_autocorrelation(signal)
    assert correlation[0] == period
    np.testing.assert_array_equal(correlation[1:], -np.ones(period - 1))


@pytest.mark.parametrize('order', sorted(mseq.PRIMITIVE_TAPS))
def test_every_order_is_maximal_and_balanced(order):
    bits = mseq.maximum_length_bits(order)
    assert bits.size == 2 ** order - 1
    # One more 1 (+amplitude) than 0 (-amplitude).
    assert int(bits.sum()) == 2 ** (order - 1)
    assert int((bits == 0).sum()) == 2 ** (order - 1) - 1
    # Two-valued autocorrelation at every shift: no shorter period exists.
    correlation = mseq.periodic_autocorrelation(np.where(bits == 1, 1.0, -1.0))
    assert correlation[0] == bits.size
    assert np.all(correlation[1:] == -1.0)


def test_amplitude_hold_and_balance_of_signal():
    signal = mseq.maximum_length_sequence(6, amplitude=0.25, hold_samples=3, periods=2)
    assert signal.size == 2 * 63 * 3
    assert set(np.unique(signal)) == {-0.25, 0.25}
    chips = signal[: 63 * 3].reshape(63, 3)
    assert np.all(chips == chips[:, :1])
    assert np.count_nonzero(chips[:, 0] > 0) - np.count_nonzero(chips[:, 0] < 0) == 1
    np.testing.assert_array_equal(signal[: 189], signal[189:])


def test_other_seed_gives_a_cyclic_shift():
    reference = mseq.maximum_length_bits(8)
    shifted = mseq.maximum_length_bits(8, initial_state=0b10110001)
    assert not np.array_equal(reference, shifted)
    matches = [np.array_equal(np.roll(reference, k), shifted) for k in range(reference.size)]
    assert sum(matches) == 1


def test_excitation_length_and_order_choice():
    signal = mseq.excitation(10000, amplitude=2.0, hold_samples=4)
    assert signal.size == 10000
    order = mseq.default_order(10000, 4)
    assert (2 ** order - 1) * 4 * 4 >= 10000
    assert (2 ** (order - 1) - 1) * 4 * 4 < 10000


def test_invalid_arguments():
    with pytest.raises(ValueError):
        mseq.maximum_length_bits(21)
    with pytest.raises(ValueError):
        mseq.maximum_length_bits(5, initial_state=0)
    with pytest.raises(ValueError):
        mseq.maximum_length_sequence(5, hold_samples=0)
