"""The NMPC's reference heading follows the branch of the heading estimate."""

import numpy as np

from roboat import Racetrack
from roboat.control.nmpc import NMPC
from roboat.control.rules import heading_turns


def test_turns_are_whole_and_only_beyond_half_a_turn():
    assert heading_turns(0.1 + 2 * np.pi + 0.5, 0.1) == 1
    assert heading_turns(0.1 + 3.0, 0.1) == 0  # within half a turn: unchanged
    assert heading_turns(0.1 - 4 * np.pi - 0.5, 0.1) == -2


def test_a_platform_that_spun_a_turn_is_not_unwound():
    """A heading estimate that runs one turn ahead (a transient spin) moves the reference
    heading with it: afterwards the NMPC corrects the remainder the short way."""
    track = Racetrack()
    mpc = NMPC(learn="gains")
    xr = track.sample(0.0, mpc.N, mpc.Ts)
    x = xr[0].copy()
    mpc.initialize(x, np.ones(3), xr)
    for k in range(14):  # 0.47 rad per sample ahead of the reference: one turn and a bit
        x[2] += 0.47
        mpc.feedback(x, np.ones(3))
        mpc.advance(track.state((k + 1 + mpc.N) * mpc.Ts), np.zeros(3))
    assert x[2] > 2 * np.pi
    assert abs(mpc.solver.p[0, 2] - x[2]) < np.pi  # the reference follows the branch
    for k in range(14, 17):  # the estimate stays: the plan turns back 0.3 rad, not a turn
        tau = mpc.feedback(x, np.ones(3))
        mpc.advance(track.state((k + 1 + mpc.N) * mpc.Ts), np.zeros(3))
    assert abs(mpc.solver.p[0, 2] - x[2]) < 0.5
    assert tau[2] < 0 and abs(tau[2]) < 40.0
