"""Evaluation metrics of section 4 of the paper: ACR, success rate and relative stability.

Each function takes the finished episodes of a run, oldest first, and returns ``nan`` when there
are none.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["average_cumulative_reward", "relative_stability", "success_rate"]


def _check_window(window: int) -> None:
    if int(window) != window or window <= 0:
        raise ValueError(f"window must be a positive integer, got {window}")


def average_cumulative_reward(returns: Sequence[float] | np.ndarray, window: int = 100) -> float:
    """Average cumulative reward (ACR): mean return of the last ``window`` episodes.

    :param returns: episode returns, oldest first.
    :param window: number of most recent episodes (100 in the paper).
    :return: the mean, or ``nan`` with no episodes.
    """
    _check_window(window)
    r = np.asarray(returns, dtype=np.float64).reshape(-1)
    if r.size == 0:
        return float("nan")
    return float(r[-window:].mean())


def success_rate(successes: Sequence[bool] | np.ndarray, window: int = 100) -> float:
    """Success rate (SR): share of the last ``window`` episodes with at least one success step.

    :param successes: per-episode success flags, oldest first.
    :param window: number of most recent episodes.
    :return: share in ``[0, 1]``, or ``nan`` with no episodes.
    """
    _check_window(window)
    s = np.asarray(successes, dtype=bool).reshape(-1)
    if s.size == 0:
        return float("nan")
    return float(s[-window:].mean())


def relative_stability(
    returns: Sequence[float] | np.ndarray,
    lengths: Sequence[int] | np.ndarray,
    offset: float,
    window: int = 100,
) -> float:
    """Relative stability R-S (Ororbia & Mali 2023, as used in section 4); lower is better.

    ``C_e = returns[e] + offset * lengths[e]`` (the episode's sum of ``r + offset``),
    ``A = movavg_window(C)`` ('valid' mode; with fewer than ``window`` episodes the single mean
    of all ``C``), ``M = max(C)`` (1 when it is 0), and R-S is the mean of ``|A - M| / |M|`` over
    the last ``window`` entries of ``A``.

    :param returns: episode returns, oldest first.
    :param lengths: episode lengths (in the steps ``offset`` is per), same order.
    :param offset: per-step reward offset; the authors' code shifts the sparse per-step rewards so
        that ``C_e`` is positive for good episodes (per suite: ``sb3_raif.envs.suites``, ``rs_offset``).
        ``lengths`` must count the same steps the offset is per.
    :param window: moving-average window and number of averaged entries.
    :return: R-S, or ``nan`` with no episodes.
    """
    _check_window(window)
    r = np.asarray(returns, dtype=np.float64).reshape(-1)
    n = np.asarray(lengths, dtype=np.float64).reshape(-1)
    if r.size != n.size:
        raise ValueError(f"returns and lengths must have equal lengths, got {r.size} and {n.size}")
    if r.size == 0:
        return float("nan")
    c = r + offset * n
    if c.size < window:
        a = np.array([c.mean()])
    else:
        a = np.convolve(c, np.ones(window) / window, mode="valid")
    m = c.max()
    if m == 0.0:
        m = 1.0
    return float(np.mean(np.abs(a[-window:] - m) / abs(m)))
