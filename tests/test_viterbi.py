"""HSMM Viterbi against brute-force enumeration of all segmentations."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from gtn_torch.errors import GtnInputError
from gtn_torch.skills.viterbi import (
    endpoint_log_obs,
    gaussian_log_durations,
    hsmm_viterbi,
    left_to_right_chain,
    segments_from_states,
)


def _compositions(T: int, d_max: int):
    """All tuples of durations in 1..d_max summing to T."""
    if T == 0:
        yield ()
        return
    for d in range(1, min(d_max, T) + 1):
        for rest in _compositions(T - d, d_max):
            yield (d, *rest)


def brute_force(log_obs, log_init, log_trans, log_dur, log_final):
    """Best score over every segmentation (same end convention: last segment ends at T, scored by p(d))."""
    T, K = log_obs.shape
    d_max = log_dur.shape[1]
    best, best_seq = -math.inf, None
    for durs in _compositions(T, d_max):
        for ks in itertools.product(range(K), repeat=len(durs)):
            if any(a == b for a, b in zip(ks, ks[1:])):
                continue
            score = float(log_init[ks[0]]) + float(log_final[ks[-1]])
            t = 0
            for i, (k, d) in enumerate(zip(ks, durs)):
                if i > 0:
                    score += float(log_trans[ks[i - 1], k])
                score += float(log_dur[k, d - 1]) + float(log_obs[t : t + d, k].sum())
                t += d
            if score > best:
                best, best_seq = score, [k for k, d in zip(ks, durs) for _ in range(d)]
    return best, best_seq


def _score(seq, log_obs, log_init, log_trans, log_dur, log_final):
    segs = segments_from_states(torch.tensor(seq))
    score = float(log_init[segs[0][0]]) + float(log_final[segs[-1][0]])
    t = 0
    for i, (k, d) in enumerate(segs):
        if i > 0:
            score += float(log_trans[segs[i - 1][0], k])
        score += float(log_dur[k, d - 1]) + float(log_obs[t : t + d, k].sum())
        t += d
    return score


def _random_problem(gen, T, K, d_max, sparse_obs):
    log_obs = torch.randn(T, K, generator=gen, dtype=torch.float64)
    if sparse_obs:  # endpoint-only: unobserved rows are exactly 0
        log_obs[1:-1] = 0.0
    # some impossible emissions
    log_obs[torch.rand(T, K, generator=gen) < 0.15] = -math.inf
    log_init = torch.log_softmax(torch.randn(K, generator=gen, dtype=torch.float64), 0)
    log_trans = torch.log_softmax(torch.randn(K, K, generator=gen, dtype=torch.float64), 1)
    log_trans[torch.rand(K, K, generator=gen) < 0.2] = -math.inf
    log_dur = torch.log_softmax(torch.randn(K, d_max, generator=gen, dtype=torch.float64), 1)
    log_final = torch.log_softmax(torch.randn(K, generator=gen, dtype=torch.float64), 0)
    return log_obs, log_init, log_trans, log_dur, log_final


@pytest.mark.parametrize("seed", range(40))
def test_matches_brute_force(seed):
    gen = torch.Generator().manual_seed(seed)
    T = 1 + seed % 7
    K = 1 + (seed // 7) % 3
    d_max = 1 + seed % 4
    prob = _random_problem(gen, T, K, d_max, sparse_obs=seed % 2 == 0)
    best, _ = brute_force(*prob)
    if best == -math.inf:
        with pytest.raises(GtnInputError, match="no segmentation"):
            hsmm_viterbi(*prob)
        return
    states, log_prob = hsmm_viterbi(*prob)
    assert states.shape == (T,)
    assert float(log_prob) == pytest.approx(best, abs=1e-9)
    # the returned sequence must achieve that score (ties may pick another optimum)
    assert _score(states.tolist(), *prob) == pytest.approx(best, abs=1e-9)


def test_some_random_problems_feasible():
    """Guard that the brute-force test above exercises the non-raising path on most seeds."""
    feasible = 0
    for seed in range(40):
        gen = torch.Generator().manual_seed(seed)
        T, K, d_max = 1 + seed % 7, 1 + (seed // 7) % 3, 1 + seed % 4
        feasible += brute_force(*_random_problem(gen, T, K, d_max, seed % 2 == 0))[0] > -math.inf
    assert feasible >= 15


def test_batched_equals_per_problem():
    gen = torch.Generator().manual_seed(3)
    probs = [_random_problem(gen, 7, 3, 4, sparse_obs=False) for _ in range(6)]
    for p in probs:  # make every problem feasible: no -inf anywhere
        for x in p:
            x[torch.isinf(x)] = -5.0
    stacked = [torch.stack([p[i] for p in probs]).reshape(2, 3, *probs[0][i].shape) for i in range(5)]
    states, log_prob = hsmm_viterbi(*stacked)
    assert states.shape == (2, 3, 7) and log_prob.shape == (2, 3)
    for j, p in enumerate(probs):
        s1, l1 = hsmm_viterbi(*p)
        assert torch.equal(states.reshape(6, 7)[j], s1)
        assert float(log_prob.reshape(6)[j]) == pytest.approx(float(l1), abs=1e-12)


def test_left_to_right_visits_every_component_in_order():
    K, T, d_max = 4, 30, 20
    log_init, log_trans, log_final = left_to_right_chain(K)
    log_dur = gaussian_log_durations(torch.tensor([3.0, 10.0, 5.0, 12.0]), torch.full((K,), 1.0), d_max)
    gen = torch.Generator().manual_seed(0)
    log_obs = endpoint_log_obs(T, torch.randn(K, generator=gen, dtype=torch.float64))
    states, log_prob = hsmm_viterbi(log_obs, log_init, log_trans, log_dur, log_final)
    segs = segments_from_states(states)
    assert [k for k, _ in segs] == [0, 1, 2, 3]
    # durations sum to T = sum of the means, so the Gaussian mode is exactly attainable
    assert [d for _, d in segs] == [3, 10, 5, 12]
    assert float(log_prob) == pytest.approx(
        _score(states.tolist(), log_obs, log_init, log_trans, log_dur, log_final), abs=1e-9
    )


def test_left_to_right_small_matches_brute_force():
    K, T, d_max = 3, 7, 4
    log_init, log_trans, log_final = left_to_right_chain(K)
    gen = torch.Generator().manual_seed(1)
    log_dur = torch.log_softmax(torch.randn(K, d_max, generator=gen, dtype=torch.float64), 1)
    start, goal = torch.randn(2, K, generator=gen, dtype=torch.float64)
    log_obs = endpoint_log_obs(T, start, goal)
    best, seq = brute_force(log_obs, log_init, log_trans, log_dur, log_final)
    states, log_prob = hsmm_viterbi(log_obs, log_init, log_trans, log_dur, log_final)
    assert float(log_prob) == pytest.approx(best, abs=1e-9)
    assert states.tolist() == seq
    assert states[0] == 0 and states[-1] == K - 1


def test_left_to_right_infeasible_horizon():
    K, d_max = 3, 2
    log_init, log_trans, log_final = left_to_right_chain(K)
    log_dur = torch.zeros(K, d_max)
    for T in (2, 7):  # T < K or T > K * Dmax
        with pytest.raises(GtnInputError, match="no segmentation"):
            hsmm_viterbi(torch.zeros(T, K), log_init, log_trans, log_dur, log_final)


def test_gaussian_log_durations_normalised_and_shaped():
    mu = torch.tensor([[2.0, 50.0], [1.0, 7.0]])
    sigma = torch.tensor([[0.5, 1.0], [1e-9, 3.0]])
    ld = gaussian_log_durations(mu, sigma, 10)
    assert ld.shape == (2, 2, 10)
    assert torch.allclose(ld.exp().sum(-1), torch.ones(2, 2, dtype=torch.float64))
    assert torch.isfinite(ld).all()
    d = torch.arange(1, 11, dtype=torch.float64)
    ref = torch.exp(-0.5 * ((d - 7.0) / 3.0) ** 2)
    assert torch.allclose(ld[1, 1].exp(), ref / ref.sum())
    assert int(ld[0, 1].argmax()) == 9  # mean beyond Dmax: mass piles at Dmax
    with pytest.raises(GtnInputError, match="sigma"):
        gaussian_log_durations(torch.ones(2), torch.tensor([1.0, 0.0]), 5)


def test_bad_inputs():
    K, T = 3, 5
    li, lt, lf = left_to_right_chain(K)
    ld = torch.zeros(K, 4)
    with pytest.raises(GtnInputError, match=r"log_init: expected shape \(\.\.\., 3\)"):
        hsmm_viterbi(torch.zeros(T, K), torch.zeros(4), lt, ld)
    with pytest.raises(GtnInputError, match="log_trans"):
        hsmm_viterbi(torch.zeros(T, K), li, torch.zeros(K, K + 1), ld)
    with pytest.raises(GtnInputError, match="log_dur"):
        hsmm_viterbi(torch.zeros(T, K), li, lt, torch.zeros(K + 1, 4))
    with pytest.raises(GtnInputError, match="log_obs"):
        hsmm_viterbi(torch.zeros(T), li, lt, ld)
    bad = torch.zeros(T, K)
    bad[2, 1] = float("nan")
    with pytest.raises(GtnInputError, match="log_obs: contains NaN"):
        hsmm_viterbi(bad, li, lt, ld)
    with pytest.raises(GtnInputError, match="log_final"):
        hsmm_viterbi(torch.zeros(T, K), li, lt, ld, torch.zeros(2))


@pytest.mark.parametrize("seed", range(4))
def test_left_to_right_fast_path_equals_general_recursion(seed):
    """A left-to-right chain takes the vectorised path; one negligible but finite extra transition
    (K-1 -> 0 at -1e300) makes the same problem take the general step-by-step loop."""
    from gtn_torch.skills import viterbi

    gen = torch.Generator().manual_seed(seed)
    K, T, d_max, nb = 5, 40, 15, 3
    log_init, log_trans, log_final = left_to_right_chain(K)
    log_trans = log_trans.clone()
    log_trans[torch.arange(K - 1), torch.arange(1, K)] = -torch.rand(K - 1, generator=gen, dtype=torch.float64)
    log_dur = torch.log_softmax(torch.randn(nb, K, d_max, generator=gen, dtype=torch.float64), -1)
    log_obs = torch.randn(nb, T, K, generator=gen, dtype=torch.float64)
    log_obs[0, 3:6, 2] = -math.inf  # -inf observations exercise the duration mask
    if seed % 2:
        log_obs = endpoint_log_obs(T, log_obs[:, 0], log_obs[:, -1])
    general = log_trans.clone()
    general[K - 1, 0] = -1e300
    assert viterbi._is_left_to_right(log_init[None], log_trans.clone().fill_diagonal_(-math.inf)[None])
    assert not viterbi._is_left_to_right(log_init[None], general.clone().fill_diagonal_(-math.inf)[None])
    s_fast, lp_fast = hsmm_viterbi(log_obs, log_init, log_trans, log_dur, log_final)
    s_gen, lp_gen = hsmm_viterbi(log_obs, log_init, general, log_dur, log_final)
    assert torch.equal(s_fast, s_gen)
    assert torch.equal(lp_fast, lp_gen)
    for b in range(nb):
        assert float(lp_fast[b]) == pytest.approx(
            _score(s_fast[b].tolist(), log_obs[b], log_init, log_trans, log_dur[b], log_final), abs=1e-9
        )
