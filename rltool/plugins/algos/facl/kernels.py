"""The compiled hot loop: one whole episode of a game with two FACL agents, TD and rule accounting included.

It compiles the games' own plain-Python dynamics with numba and repeats the reference arithmetic of
:mod:`fis` and :mod:`facl` term for term, so that both engines give the same trajectories for the same noise.
"""

from __future__ import annotations

import hashlib
import inspect
import math
from pathlib import Path

import numpy as np
from numba import njit

from rltool.plugins.envs import _games, ball_balance, hallway, territory


def _drop_stale_cache() -> None:
    """Numba's on-disk cache only watches this file; drop it when the games' dynamics changed since."""
    cache_dir = Path(__file__).with_name("__pycache__")
    sources = [inspect.getsource(m) for m in (_games, hallway, ball_balance, territory)]
    stamp = hashlib.sha256("".join(sources).encode()).hexdigest()
    stamp_file = cache_dir / "kernels.dynamics-stamp"
    try:
        if stamp_file.exists() and stamp_file.read_text() == stamp:
            return
        for f in cache_dir.glob("kernels.*.nb[ic]"):
            f.unlink()
        cache_dir.mkdir(exist_ok=True)
        stamp_file.write_text(stamp)
    except OSError:  # read-only install: numba falls back to its own cache dir
        pass


_drop_stale_cache()
_jit = njit(cache=True, nogil=True)
_hallway_step = _jit(hallway.step)
_hallway_observe = _jit(hallway.observe)
_ball_step = _jit(ball_balance.step)
_ball_observe = _jit(ball_balance.observe)
_territory_step = _jit(territory.step)
_territory_observe = _jit(territory.observe)

RUNNING = _games.RUNNING
TERMINATED = _games.TERMINATED
FLAG_SUCCESS = _games.FLAG_SUCCESS
FLAG_RULE = _games.FLAG_RULE
N_FLAGS = _games.N_FLAGS


@_jit
def _step(game, state, actions, phys, rewards, flags):  # noqa: ANN001, ANN202 - numba-typed
    if game == 0:
        return _hallway_step(state, actions, phys, rewards, flags)
    if game == 1:
        return _ball_step(state, actions, phys, rewards, flags)
    return _territory_step(state, actions, phys, rewards, flags)


@_jit
def _observe(game, state, phys, obs):  # noqa: ANN001, ANN202
    if game == 0:
        _hallway_observe(state, phys, obs)
    elif game == 1:
        _ball_observe(state, phys, obs)
    else:
        _territory_observe(state, phys, obs)


@_jit
def _fire(x, first_centres, widths, counts, strides, idx, phi):  # noqa: ANN001, ANN202
    """Fill idx/phi (length 2^d) with the corner rules around x, as FIS.fire does (zeros kept)."""
    d = x.shape[0]
    base = 0
    t = np.empty(d)
    for i in range(d):
        if x[i] != x[i]:  # a NaN would index outside the consequent arrays
            raise ValueError("an observation is NaN; the game's dynamics overflowed")
        last = first_centres[i] + widths[i] * (counts[i] - 1)
        xc = min(max(x[i], first_centres[i]), last)
        pos = (xc - first_centres[i]) / widths[i]
        k = min(int(math.floor(pos)), counts[i] - 2)
        base += k * strides[i]
        t[i] = pos - k
    total = 0.0
    n = idx.shape[0]
    for corner in range(n):
        rule = base
        strength = 1.0
        for i in range(d):
            if (corner >> (d - 1 - i)) & 1:
                rule += strides[i]
                strength *= t[i]
            else:
                strength *= 1.0 - t[i]
        idx[corner] = rule
        phi[corner] = strength
        total += strength
    for corner in range(n):
        phi[corner] = phi[corner] / total


@_jit
def run_episode(
    game,
    state,
    phys,
    noise,
    learning,
    explore,
    actor,
    critic,
    fis_arrays,
    strides,
    hyper,
    account,
    td_out,
    n_fired,
    strength_sum,
    env_rules,
    returns,
    summary,
    stats,
    rule_ids,
    rule_counts,
    rule_sums,
    n_ids,
):  # noqa: ANN001, ANN201
    """Play one episode in place; return (length, status, success of agent 0, success of agent 1).

    fis_arrays: (3, d) rows first_centres, widths, counts; hyper: [α, β, σ, γ, low, high, clip_actor].
    learning, explore: (2,) booleans (update; play the noise); actor, critic, n_fired, strength_sum: (2, R);
    td_out: (max_steps, 2) filled up to the length; env_rules: (2, 2) steps fired and strength sum of the
    game's scripted rule; returns (2,).
    With ``account`` false the rule counters are left alone (the logging-off benchmark); with ``summary`` true
    the episode ends with :func:`summarize` into stats/rule_ids/rule_counts/rule_sums/n_ids (one call into
    compiled code per episode instead of two).
    """
    first_centres = fis_arrays[0]
    widths = fis_arrays[1]
    counts = fis_arrays[2].astype(np.int64)
    d = first_centres.shape[0]
    n_corners = 1 << d
    alpha, beta, sigma, gamma = hyper[0], hyper[1], hyper[2], hyper[3]
    low, high, clip_actor = hyper[4], hyper[5], hyper[6] > 0.0
    obs = np.empty((2, d))
    idx = np.empty((2, n_corners), dtype=np.int64)
    phi = np.empty((2, n_corners))
    idx_next = np.empty((2, n_corners), dtype=np.int64)
    phi_next = np.empty((2, n_corners))
    actions = np.empty(2)
    greedy = np.empty(2)
    values = np.empty(2)
    rewards = np.zeros(2)
    flags = np.zeros(N_FLAGS)
    cell = np.full(2, -1, dtype=np.int64)  # the grid cell (its lowest corner rule) being summed per agent
    cell_idx = np.empty((2, n_corners), dtype=np.int64)
    cell_n = np.zeros((2, n_corners), dtype=np.int64)
    cell_sum = np.zeros((2, n_corners))
    _observe(game, state, phys, obs)
    for a in range(2):
        _fire(obs[a], first_centres, widths, counts, strides, idx[a], phi[a])
        returns[a] = 0.0
    t = 0
    status = RUNNING
    while True:
        for a in range(2):
            u = 0.0
            v = 0.0
            for j in range(n_corners):
                u += phi[a, j] * actor[a, idx[a, j]]
            for j in range(n_corners):
                v += phi[a, j] * critic[a, idx[a, j]]
            explored = u + sigma * noise[t, a] if explore[a] else u
            actions[a] = min(max(explored, low), high)
            greedy[a] = u
            values[a] = v
        status = _step(game, state, actions, phys, rewards, flags)
        _observe(game, state, phys, obs)
        for a in range(2):
            _fire(obs[a], first_centres, widths, counts, strides, idx_next[a], phi_next[a])
            next_value = 0.0
            if status != TERMINATED:
                for j in range(n_corners):
                    next_value += phi_next[a, j] * critic[a, idx_next[a, j]]
                next_value = gamma * next_value
            delta = rewards[a] + next_value - values[a]
            td_out[t, a] = delta
            returns[a] += rewards[a]
            if learning[a]:
                played = actions[a] - greedy[a]
                for j in range(n_corners):
                    rule = idx[a, j]
                    p = phi[a, j]
                    critic[a, rule] += alpha * delta * p
                    actor[a, rule] += beta * delta * p * played
                    if clip_actor:
                        actor[a, rule] = min(max(actor[a, rule], low), high)
            if account:
                # The state stays in one cell of the grid for many steps: sum the corners' strengths
                # locally (contiguous) and add them to the per-rule counters when the cell changes.
                if idx[a, 0] != cell[a]:
                    _flush_cell(a, cell, cell_idx, cell_n, cell_sum, n_fired, strength_sum)
                    cell[a] = idx[a, 0]
                    for j in range(n_corners):
                        cell_idx[a, j] = idx[a, j]
                for j in range(n_corners):
                    p = phi[a, j]
                    cell_n[a, j] += 1 if p > 0.0 else 0
                    cell_sum[a, j] += p
                rule_strength = flags[FLAG_RULE + a]
                if rule_strength > 0.0:
                    env_rules[a, 0] += 1.0
                    env_rules[a, 1] += rule_strength
        t += 1
        if status != RUNNING:
            break
        for a in range(2):
            for j in range(n_corners):
                idx[a, j] = idx_next[a, j]
                phi[a, j] = phi_next[a, j]
    if account:
        for a in range(2):
            _flush_cell(a, cell, cell_idx, cell_n, cell_sum, n_fired, strength_sum)
    if summary:
        summarize(td_out, t, n_fired, strength_sum, stats, rule_ids, rule_counts, rule_sums, n_ids)
    return t, status, flags[FLAG_SUCCESS] > 0.0, flags[FLAG_SUCCESS + 1] > 0.0


@_jit
def _flush_cell(a, cell, cell_idx, cell_n, cell_sum, n_fired, strength_sum):  # noqa: ANN001, ANN202
    """Add agent a's sums over its current grid cell to the per-rule counters and clear them."""
    if cell[a] < 0:
        return
    for j in range(cell_idx.shape[1]):
        rule = cell_idx[a, j]
        n_fired[a, rule] += cell_n[a, j]
        strength_sum[a, rule] += cell_sum[a, j]
        cell_n[a, j] = 0
        cell_sum[a, j] = 0.0


@_jit
def summarize(td, length, n_fired, strength_sum, stats, ids, counts, sums, n_ids):  # noqa: ANN001, ANN201
    """Per agent, after an episode: its TD statistics and the rules that fired; the counters are reset.

    stats[a] = (n, mean, std with ddof=1 (nan below two steps), min, max, mean |Δ|) of td[:length, a];
    ids/counts/sums[a, :n_ids[a]] = the rules with n_fired > 0 (numbered from 1, as stored), their step counts
    and strength sums.
    Done here rather than in numpy so that logging costs the run a few microseconds per episode.
    """
    n_rules = n_fired.shape[1]
    for a in range(2):
        total = 0.0
        abs_total = 0.0
        lo = math.inf
        hi = -math.inf
        for t in range(length):
            x = td[t, a]
            total += x
            abs_total += abs(x)
            lo = min(lo, x)
            hi = max(hi, x)
        mean = total / length if length > 0 else math.nan
        dev = 0.0
        for t in range(length):
            dx = td[t, a] - mean
            dev += dx * dx
        stats[a, 0] = length
        stats[a, 1] = mean
        stats[a, 2] = math.sqrt(dev / (length - 1)) if length > 1 else math.nan
        stats[a, 3] = lo if length > 0 else math.nan
        stats[a, 4] = hi if length > 0 else math.nan
        stats[a, 5] = abs_total / length if length > 0 else math.nan
        k = 0
        for r in range(n_rules):
            c = n_fired[a, r]
            if c > 0:
                ids[a, k] = r + 1
                counts[a, k] = c
                sums[a, k] = strength_sum[a, r]
                k += 1
                n_fired[a, r] = 0
                strength_sum[a, r] = 0.0
        n_ids[a] = k
