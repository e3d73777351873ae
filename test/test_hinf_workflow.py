"""What the iteration keeps: the rules of `hinf_accel.iteration.iterate`.

The rounds here carry only what the rules read (tracking errors, new
designs, failures); the full iteration on the simulated platform is the
``hinf_design`` command (about 2.5 min), whose committed result
`test/test_hinf_platform.py` checks.
"""

import numpy as np

from hinf_accel import iteration
from parallel_platform.control import ReferenceRejected


def _round(index, errors, designs):
    return iteration.RoundResult(index=index, experiments=None,
                                 tracking_error=np.asarray(errors, dtype=float),
                                 satisfied=np.asarray(errors) <= 0.25,
                                 designs=tuple(designs), failures=(None,) * len(designs),
                                 identifications=(), spectra=())


def test_the_round_with_the_smallest_worst_axis_error_is_best():
    rounds = [_round(0, [3.2, 3.4], ['a0', 'b0']), _round(1, [0.2, 0.6], [None, 'b1']),
              _round(2, [0.6, 1.3], [None, None])]
    assert iteration._best_round(rounds) == 1
    # NaN (an axis without coherent bins) does not hide the other axis.
    assert iteration._best_round([_round(0, [np.nan, 3.0], [None, None]),
                                 _round(1, [np.nan, 0.5], [None, None])]) == 1


def test_stages_of_a_round_that_measured_worse_are_not_kept():
    best = _round(1, [0.2, 0.6], [None, 'b1'])
    kept = iteration._not_kept(best, [_round(2, [0.6, 1.3], [None, None])])
    assert kept.designs == (None, None)
    assert kept.failures[0] is None
    assert 'not kept' in kept.failures[1] and '1.3' in kept.failures[1]
    assert 'round 1' in kept.failures[1]
    np.testing.assert_array_equal(kept.tracking_error, best.tracking_error)


def test_a_stage_that_leaves_the_workspace_is_rolled_back():
    stages, stage_rounds = [['a0'], ['b0', 'b1']], [[0], [0, 1]]
    last = _round(1, [0.2, 0.6], [None, 'b1'])
    error = ReferenceRejected('reference position [0.0, -0.151, 0.0] m from home is '
                              'outside the workspace')
    kept = iteration._roll_back(last, stages, stage_rounds, error)
    assert stages == [['a0'], ['b0']] and stage_rounds == [[0], [0]]
    assert kept.designs == (None, None)
    assert kept.failures[0] is None
    assert 'rolled back' in kept.failures[1] and 'outside the workspace' in kept.failures[1]
