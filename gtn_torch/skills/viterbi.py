"""Explicit-duration (HSMM) Viterbi with endpoint-only observations (Le et al. 2021; algorithm.md §6).

A state sequence is a chain of segments ``(k_1, d_1), ..., (k_S, d_S)`` with ``d_s in 1..Dmax``,
``k_{s+1} != k_s`` and ``sum_s d_s = T``. Its log score is::

    log pi_{k_1} + sum_s [log p_{k_s}(d_s) + sum_{l in segment s} log b~_{k_s}(l)]
                 + sum_{s>1} log a_{k_{s-1} k_s} + log f_{k_S}

End convention: the last segment ends exactly at step ``T`` and its duration is scored by the full
duration probability ``p_k(d)`` (not a survival function), so a segmentation is a partition of
``1..T``. ``log f`` (``log_final``) optionally restricts or weights the component of the last
segment (the left-to-right helper forces the chain to end in its last component).

Recursion (``t`` counts steps, ``delta_t(k)``: best score of ``1..t`` with a segment of ``k`` ending
at ``t``)::

    delta_t(k) = max_d [E_{t-d}(k) + log p_k(d) + C_k(t) - C_k(t-d)]
    E_0(k) = log pi_k,   E_s(k) = max_{h != k} delta_s(h) + log a_hk

with ``C_k`` the cumulative sum of ``log b~_k``. Pre-maximising over the predecessor (``E``) gives
``O(T K^2 + T K Dmax)``; the diagonal of ``log_trans`` is ignored (durations are explicit).
``delta_1(k) = b_k(xi_1) pi_k p_k(1)`` of the paper is the ``d = 1`` case of the first segment,
which may have any duration here.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gtn_torch.errors import GtnInputError

__all__ = [
    "endpoint_log_obs",
    "gaussian_log_durations",
    "hsmm_viterbi",
    "left_to_right_chain",
    "segments_from_states",
]

_NEG_INF = -math.inf


def _check(name: str, x: torch.Tensor, trailing: tuple[int | None, ...], desc: str) -> None:
    if not isinstance(x, torch.Tensor):
        raise GtnInputError(f"{name}: expected a torch.Tensor of shape {desc}, got {type(x).__name__}")
    nd = len(trailing)
    if x.dim() < nd or any(e is not None and s != e for s, e in zip(x.shape[x.dim() - nd :], trailing)):
        raise GtnInputError(f"{name}: expected shape {desc}, got {tuple(x.shape)}")
    if torch.isnan(x).any():
        raise GtnInputError(f"{name}: contains NaN")
    if torch.isposinf(x).any():
        raise GtnInputError(f"{name}: contains +inf (log-probabilities must be <= finite values)")


def hsmm_viterbi(
    log_obs: torch.Tensor,
    log_init: torch.Tensor,
    log_trans: torch.Tensor,
    log_dur: torch.Tensor,
    log_final: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Most likely HSMM state sequence of length ``T`` (see the module docstring for the model).

    Args:
        log_obs: ``(..., T, K)`` log emission ``log b~_k(t)``; 0 for unobserved steps, ``-inf`` allowed.
        log_init: ``(..., K)`` log initial probabilities ``log pi_k``.
        log_trans: ``(..., K, K)`` log transitions ``log a_hk`` (row h = from); diagonal ignored.
        log_dur: ``(..., K, Dmax)`` with ``log_dur[k, d-1] = log p_k(d)``.
        log_final: optional ``(..., K)`` log weight of the component of the last segment.

    Returns:
        ``(states, log_prob)``: ``states (..., T)`` long component index per step and
        ``log_prob (...)`` the log score of that sequence (batch shape = broadcast of the inputs').

    Raises:
        GtnInputError: bad shapes, NaN/+inf, or no segmentation with a finite score.
    """
    _check("log_obs", log_obs, (None, None), "(..., T, K)")
    T, K = log_obs.shape[-2:]
    if T < 1 or K < 1:
        raise GtnInputError(f"log_obs: expected T >= 1 and K >= 1, got shape {tuple(log_obs.shape)}")
    _check("log_init", log_init, (K,), f"(..., {K})")
    _check("log_trans", log_trans, (K, K), f"(..., {K}, {K})")
    _check("log_dur", log_dur, (K, None), f"(..., {K}, Dmax)")
    d_max = log_dur.shape[-1]
    if d_max < 1:
        raise GtnInputError(f"log_dur: expected Dmax >= 1, got shape {tuple(log_dur.shape)}")
    if log_final is None:
        log_final = torch.zeros(K, dtype=log_obs.dtype)
    _check("log_final", log_final, (K,), f"(..., {K})")

    dtype = torch.float64
    shapes = (log_obs.shape[:-2], log_init.shape[:-1], log_trans.shape[:-2], log_dur.shape[:-2])
    try:
        batch = torch.broadcast_shapes(*shapes, log_final.shape[:-1])
    except RuntimeError:
        raise GtnInputError(
            f"hsmm_viterbi: batch shapes of log_obs/log_init/log_trans/log_dur/log_final "
            f"{[tuple(x) for x in (*shapes, log_final.shape[:-1])]} do not broadcast"
        ) from None
    nb = math.prod(batch)
    # Argmax decoding carries no gradient; detach so the numpy views below are allowed.
    log_obs, log_init, log_trans, log_dur, log_final = (
        x.detach() for x in (log_obs, log_init, log_trans, log_dur, log_final)
    )
    obs = log_obs.to(dtype).expand(*batch, T, K).reshape(nb, T, K)
    init = log_init.to(dtype).expand(*batch, K).reshape(nb, K)
    trans = log_trans.to(dtype).expand(*batch, K, K).reshape(nb, K, K).clone()
    dur = log_dur.to(dtype).expand(*batch, K, d_max).reshape(nb, K, d_max)
    final = log_final.to(dtype).expand(*batch, K).reshape(nb, K)
    trans.diagonal(dim1=-2, dim2=-1).fill_(_NEG_INF)  # explicit durations: no self-transitions

    # Cumulative sums of the finite part; -inf entries are handled by a duration mask instead,
    # because C(t) - C(s) with infinite C would give NaN.
    neg = torch.isneginf(obs)
    csum = torch.zeros(nb, T + 1, K, dtype=dtype)
    csum[:, 1:] = torch.cumsum(obs.masked_fill(neg, 0.0), dim=1)
    # last[t, k] = 1-based index of the latest -inf step <= t (0 if none); valid d <= t - last.
    steps = torch.arange(1, T + 1).view(1, T, 1)
    last = torch.cummax(torch.where(neg, steps, torch.zeros_like(steps)), dim=1).values  # (nb, T, K)
    # Window layout: index i of the Dmax-window holds duration d = Dmax - i (oldest start first).
    d_of_i = torch.arange(d_max, 0, -1)  # (Dmax,)
    allowed = d_of_i.view(1, 1, d_max, 1) <= (steps.view(1, T, 1, 1) - last.unsqueeze(2))  # (nb,T,Dmax,K)
    w = dur.flip(-1).transpose(1, 2).unsqueeze(1).expand(nb, T, d_max, K)
    w = w.masked_fill(~allowed, _NEG_INF).permute(1, 2, 0, 3).numpy()  # (T, Dmax, nb, K)
    c_t = csum.transpose(0, 1).numpy()  # (T+1, nb, K)
    trans_np = trans.numpy()

    # The recursion is sequential in t over tiny arrays: numpy's per-call overhead is several times
    # lower than torch's (measured 2.5 ms vs 10 ms for T=200, K=6, Dmax=80).
    # fbuf[j] = E_s - C(s) for segment start s = j - (Dmax - 1); earlier rows are -inf padding.
    fbuf = np.full((d_max + T - 1, nb, K), _NEG_INF)
    fbuf[d_max - 1] = init.numpy()
    # Only maxima in the forward pass; the few argmaxes the backtrace needs are recomputed there.
    deltas = np.empty((T + 1, nb, K))
    if _is_left_to_right(init, trans):
        _forward_left_to_right(fbuf, deltas, w, c_t, trans_np, T, d_max)
    else:
        for t in range(1, T + 1):
            delta = (fbuf[t - 1 : t - 1 + d_max] + w[t - 1]).max(axis=0) + c_t[t]  # (nb, K)
            deltas[t] = delta
            if t < T:
                e = (delta[:, :, None] + trans_np).max(axis=1)  # max over the predecessor h
                np.subtract(e, c_t[t], out=fbuf[t + d_max - 1])
    scores = torch.from_numpy(deltas[T]) + final
    log_prob, k_last = scores.max(dim=-1)
    bad = ~torch.isfinite(log_prob)
    if bad.any():
        first = int(torch.nonzero(bad)[0, 0])
        raise GtnInputError(
            f"hsmm_viterbi: no segmentation of T={T} steps has a finite score (batch item {first}); "
            "check that T is reachable with the durations (e.g. K <= T <= K*Dmax for a left-to-right chain)"
        )

    kl = k_last.tolist()
    out = torch.empty(nb, T, dtype=torch.long)
    for bi in range(nb):
        t, k = T, kl[bi]
        seq = [0] * T
        while t > 0:  # at most T segments; each needs one Dmax- and one K-argmax
            i = int(np.argmax(fbuf[t - 1 : t - 1 + d_max, bi, k] + w[t - 1, :, bi, k]))
            d = d_max - i
            s = t - d
            seq[s:t] = [k] * d
            if s > 0:
                k = int(np.argmax(deltas[s, bi] + trans_np[bi, :, k]))
            t = s
        out[bi] = torch.tensor(seq, dtype=torch.long)
    return out.reshape(*batch, T), log_prob.reshape(batch)


def _is_left_to_right(init: torch.Tensor, trans: torch.Tensor) -> bool:
    """True if every batch item starts in component 0 and only moves k -> k+1 (trans: diagonal already -inf)."""
    K = init.shape[-1]
    if K < 2:
        return False
    step = torch.zeros(K, K, dtype=torch.bool)
    idx = torch.arange(K - 1)
    step[idx, idx + 1] = True
    return bool(torch.isneginf(init[:, 1:]).all()) and bool(torch.isneginf(trans[:, ~step]).all())


def _forward_left_to_right(fbuf, deltas, w, c_t, trans_np, T: int, d_max: int) -> None:
    """The forward pass of :func:`hsmm_viterbi` for a left-to-right chain, filling ``fbuf`` and ``deltas``
    with the same values as the general step-by-step loop.

    Component k's segment can only follow component k-1's, so ``E_s(k) = delta_s(k-1) + a_{k-1,k}`` and
    ``delta_t(k) = max_d [E_{t-d}(k) - C_k(t-d) + log p_k(d)] + C_k(t)`` is, for all t at once, a max over
    a sliding window: K vectorised steps (one numpy op each) instead of T sequential ones.

    fbuf: (Dmax + T - 1, nb, K) with row Dmax - 1 = log pi and -inf above; deltas: (T + 1, nb, K) out;
    w: (T, Dmax, nb, K) masked reversed duration table; c_t: (T + 1, nb, K); trans_np: (nb, K, K).
    """
    from numpy.lib.stride_tricks import sliding_window_view

    K = fbuf.shape[-1]
    for k in range(K):
        if k > 0:
            # Same operation order as the general loop: (delta + a) - C.
            fbuf[d_max : d_max + T - 1, :, k] = (deltas[1:T, :, k - 1] + trans_np[:, k - 1, k]) - c_t[1:T, :, k]
        win = sliding_window_view(fbuf[:, :, k], d_max, axis=0)  # (T, nb, Dmax): rows t-1 .. t-2+Dmax
        deltas[1:, :, k] = (win + w[:, :, :, k].transpose(0, 2, 1)).max(axis=-1) + c_t[1:, :, k]


def segments_from_states(states: torch.Tensor) -> list[tuple[int, int]]:
    """Run-length encoding ``[(component, duration), ...]`` of a ``(T,)`` state sequence."""
    if not isinstance(states, torch.Tensor) or states.dim() != 1:
        got = tuple(states.shape) if isinstance(states, torch.Tensor) else type(states).__name__
        raise GtnInputError(f"states: expected shape (T,), got {got}")
    segs: list[tuple[int, int]] = []
    for k in states.tolist():
        if segs and segs[-1][0] == k:
            segs[-1] = (k, segs[-1][1] + 1)
        else:
            segs.append((k, 1))
    return segs


def gaussian_log_durations(
    mu: torch.Tensor, sigma: torch.Tensor, d_max: int, min_sigma: float = 1e-3
) -> torch.Tensor:
    """Log duration table from Gaussians truncated to ``1..d_max`` and normalised.

    ``p_k(d) ∝ N(d | mu_k, sigma_k^2)`` evaluated at the integers and normalised over ``1..d_max`` in
    the log domain (so a sharp or far-away Gaussian still gives a finite, normalised table).

    Args:
        mu: ``(..., K)`` mean durations in steps.
        sigma: ``(..., K)`` standard deviations in steps (> 0; clamped below at ``min_sigma``).
        d_max: largest duration.

    Returns:
        ``(..., K, d_max)`` with ``out[..., k, d-1] = log p_k(d)``.
    """
    if not isinstance(d_max, int) or d_max < 1:
        raise GtnInputError(f"d_max: expected an int >= 1, got {d_max!r}")
    mu = torch.as_tensor(mu, dtype=torch.float64)
    sigma = torch.as_tensor(sigma, dtype=torch.float64)
    if not torch.isfinite(mu).all() or not torch.isfinite(sigma).all():
        raise GtnInputError("mu/sigma: duration parameters must be finite")
    if (sigma <= 0).any():
        raise GtnInputError(f"sigma: expected > 0, got min {float(sigma.min())}")
    try:
        mu, sigma = torch.broadcast_tensors(mu, sigma)
    except RuntimeError:
        raise GtnInputError(
            f"mu/sigma: shapes {tuple(mu.shape)} and {tuple(sigma.shape)} do not broadcast"
        ) from None
    sigma = sigma.clamp_min(min_sigma)
    d = torch.arange(1, d_max + 1, dtype=torch.float64)
    logp = -0.5 * ((d - mu.unsqueeze(-1)) / sigma.unsqueeze(-1)) ** 2
    return logp - torch.logsumexp(logp, dim=-1, keepdim=True)


def left_to_right_chain(n_components: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Topology of one branch: components ``0 -> 1 -> ... -> K-1``, each visited once, in order.

    With endpoint-only observations nothing would otherwise pull the sequence to the end of the
    skill, so the chain must start in component 0 and **end in component K-1**: ``log_final`` puts
    all mass on the last component. Every component therefore gets at least one step, which needs
    ``K <= T <= K * Dmax``.

    Returns:
        ``(log_init (K,), log_trans (K, K), log_final (K,))`` for :func:`hsmm_viterbi`.
    """
    if not isinstance(n_components, int) or n_components < 1:
        raise GtnInputError(f"n_components: expected an int >= 1, got {n_components!r}")
    K = n_components
    log_init = torch.full((K,), _NEG_INF, dtype=torch.float64)
    log_init[0] = 0.0
    log_trans = torch.full((K, K), _NEG_INF, dtype=torch.float64)
    idx = torch.arange(K - 1)
    log_trans[idx, idx + 1] = 0.0
    log_final = torch.full((K,), _NEG_INF, dtype=torch.float64)
    log_final[-1] = 0.0
    return log_init, log_trans, log_final


def endpoint_log_obs(
    T: int, log_lik_start: torch.Tensor, log_lik_goal: torch.Tensor | None = None
) -> torch.Tensor:
    """``(..., T, K)`` log-emission matrix observed only at the first (and optionally last) step.

    Args:
        T: number of steps (>= 1; with a goal and ``T == 1`` both terms land on the single step).
        log_lik_start: ``(..., K)`` ``log N(xi_1 | mu_hat_k, Sigma_hat_k)``.
        log_lik_goal: optional ``(..., K)`` log-likelihood of the goal at the last step.
    """
    if not isinstance(T, int) or T < 1:
        raise GtnInputError(f"T: expected an int >= 1, got {T!r}")
    _check("log_lik_start", log_lik_start, (None,), "(..., K)")
    K = log_lik_start.shape[-1]
    batch = log_lik_start.shape[:-1]
    if log_lik_goal is not None:
        _check("log_lik_goal", log_lik_goal, (K,), f"(..., {K})")
        batch = torch.broadcast_shapes(batch, log_lik_goal.shape[:-1])
    out = torch.zeros(*batch, T, K, dtype=torch.float64)
    out[..., 0, :] = log_lik_start.to(torch.float64)
    if log_lik_goal is not None:
        out[..., -1, :] += log_lik_goal.to(torch.float64)
    return out
