"""Traces of any length feed the aligners and the fits (issue 24, item 5): short episodes and the ends of
cut segments count, with the same numbers as the same steps in whole traces."""

from __future__ import annotations

import numpy as np
import pytest

from maxdt_ros.core.align import AlignContext, Traces, align
from maxdt_ros.core.align._linear import fit_dynamics, state_std
from maxdt_ros.core.env import InProcessEnv
from maxdt_ros.core.lqr import lqr_policy
from maxdt_ros.core.policy import LinearGaussianPolicy
from maxdt_ros.core.systems import make_system
from maxdt_ros.core.transfer import sample_traces

DEV_SEED = 1000


def _split(tr: Traces, cuts=(3, 9)) -> Traces:
    """Each trace cut into pieces at the steps ``cuts`` (sharing the state at a cut): the same steps."""
    S, A = [], []
    for s, a in zip(tr.states, tr.actions):
        edges = [0, *cuts, a.shape[0]]
        for lo, hi in zip(edges[:-1], edges[1:]):
            S.append(s[lo:hi + 1])
            A.append(a[lo:hi])
    return Traces.ragged(S, A)


def _pair():
    sysm = make_system("cart_pole")
    rng = np.random.default_rng(DEV_SEED)
    src = sample_traces(InProcessEnv(sysm), lqr_policy(sysm, 3.0), 8, rng, 60)
    tgt = sample_traces(InProcessEnv(sysm), LinearGaussianPolicy.zeros(4, 1, 3.0), 6, rng, 25)
    return sysm, Traces(src.states, src.actions), Traces(tgt.states, tgt.actions)


def test_ragged_traces_pad_and_mask():
    tr = Traces.ragged([np.zeros((3, 2)), np.ones((5, 2))], [np.zeros((2, 1)), np.ones((4, 1))], dt=0.1)
    assert tr.states.shape == (2, 5, 2) and tr.lengths.tolist() == [2, 4] and tr.dt == 0.1
    assert np.isnan(tr.states[0, 3:]).all() and np.isnan(tr.actions[0, 2:]).all()
    assert tr.state_points().shape == (3 + 5, 2) and tr.step_pairs()[1].shape == (2 + 4, 1)
    assert Traces(np.zeros((2, 4, 1)), lengths=[3, 3]).lengths is None  # whole traces: the plain case
    with pytest.raises(ValueError, match="lengths must be 2 whole numbers of steps in 1..3"):
        Traces(np.zeros((2, 4, 1)), lengths=[0, 3])
    with pytest.raises(ValueError, match="H_i >= 1"):
        Traces.ragged([np.zeros((1, 2))])


def test_fit_of_cut_traces_is_the_fit_of_the_whole_ones():
    sysm, src, tgt = _pair()
    pieces = _split(tgt)
    assert pieces.states.shape[0] == 3 * tgt.states.shape[0] and pieces.lengths.max() == 16
    for region in (None, 2.0):
        a, b = fit_dynamics(tgt, sysm, region=region), fit_dynamics(pieces, sysm, region=region)
        assert a.samples == b.samples == 6 * 25 if region is None else a.samples == b.samples
        for key in ("F", "G", "b"):
            np.testing.assert_allclose(getattr(b, key), getattr(a, key), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(state_std(pieces), state_std(tgt) * 0 + np.std(pieces.state_points(), axis=0),
                               rtol=1e-12)


def test_dynamics_aligner_on_cut_target_traces_gives_the_same_map():
    """Same domain (intertwine): χ_S depends on the fitted models (the same steps: equal to 1e-9) and on the
    traces' state spread, which the cuts change a little (each cut state counted twice): measured 2.7e-5."""
    sysm, src, tgt = _pair()
    ctx = AlignContext(sysm, sysm)
    whole = align("dynamics", src, tgt, {}, ctx)
    cut = align("dynamics", src, _split(tgt), {}, ctx)
    assert whole.metadata["mode"] == cut.metadata["mode"] == "intertwine"
    np.testing.assert_allclose(cut.chi_s, whole.chi_s, rtol=0, atol=1e-4)
    np.testing.assert_allclose(cut.metadata["action_map"], whole.metadata["action_map"], rtol=1e-4)
    # the points counted are the data, not the padding
    assert cut.metadata["n_target"] == _split(tgt).state_points().shape[0]
    for name in ("uma", "gw"):
        m = align(name, src, _split(tgt), {}, ctx)
        assert np.all(np.isfinite(m.chi_s)) and np.any(m.chi_s)
