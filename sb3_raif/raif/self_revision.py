"""Prior self-revision (appendix C, Algorithm 1 of the paper): preference rates of one episode.

Pure numpy (no torch): it runs in the episode-end callback, before the episode enters the
replay buffers.

Indexing. An episode of T env steps has observations ``o_0 .. o_{T-1}`` on which actions
``a_0 .. a_{T-1}`` were taken; ``is_expert[t]`` flags ``a_t`` and ``is_success[t]`` is the
``info["is_success"]`` returned by step t, i.e. it describes the observation ``o_{t+1}`` that
``a_t`` led to. Hence the two outputs are offset by one:

* ``refresh_weight[t]`` belongs to action ``a_t`` (soft mask of the actor-refresh term, eq. 10);
* ``rho[t]`` belongs to observation ``o_t`` (scale of the CRSPP contrastive loss, eq. 5), so the
  positive rate of ``a_{t-1}`` lands on ``o_t``, the state it reached, and ``rho[0] = 0``
  (Algorithm 1: "first state is neutral").

Expert steps and the negative part (why no expert mask is applied). DESIGN.md section 3 says the
negative rate applies "only in failed episodes and non-expert steps". Algorithm 1 has the line
``m^- <- m^- * (1 - p)`` ("no negative rate in expert steps"), but its first line already
replaced ``p`` by ``p * k``. In a failed episode ``k = 0``, so ``p * k = 0`` and ``(1 - p) = 1``
for every step; in a successful episode ``m^-`` is zeroed anyway by ``(1 - k)``. The expert mask
is therefore a no-op in Algorithm 1 as written: expert steps of a failed episode do get the
negative rate. We follow Algorithm 1 (and the formula this module was specified with) and apply
no separate expert mask. Algorithm 1 also clips ``rho`` to ``[0, 1]``, which would erase the
negative part its own text asks for; we clip to ``[-1, 1]`` (the range stated in appendix C).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["preference_rates"]


def _as_flags(x: npt.ArrayLike, name: str) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {arr.shape}")
    if arr.dtype != np.bool_:
        if arr.size and not np.all((arr == 0) | (arr == 1)):
            raise ValueError(f"{name} must be boolean (or 0/1), got values {np.unique(arr)[:5]}")
        arr = arr.astype(bool)
    return arr


def preference_rates(
    is_expert: npt.ArrayLike,
    is_success: npt.ArrayLike,
    alpha: float = 0.4,
    beta: float = 0.3,
    eps: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray]:
    """Self-revised preference rates ``rho`` and actor-refresh weights of one finished episode.

    With ``p = is_expert``, ``d = is_success``, ``k = any(d)`` (Algorithm 1):

    * positive carry, backwards from ``m+[T] = p[T-1] * k``:
      ``m+[t] = max(alpha * m+[t+1], d[t])``, set to 0 when below ``eps`` (cuts the decaying tail);
    * ``refresh_weight[t] = clip(p[t] * k + m+[t], 0, 1)`` (expert actions of successful episodes
      count fully);
    * ``neg[t] = -beta ** (T - 1 - t)`` if ``k`` is false, else 0 (decays back from the end);
    * ``rho[0] = 0`` and ``rho[t] = clip(refresh_weight[t - 1] + neg[t], -1, 1)`` for ``t >= 1``.

    :param is_expert: ``(T,)`` bool, the action of step t came from the expert.
    :param is_success: ``(T,)`` bool, ``info["is_success"]`` of step t.
    :param alpha: success discount rate (0.4).
    :param beta: failure decay rate (0.3).
    :param eps: positive-carry quantisation threshold (1e-3).
    :return: ``(rho, refresh_weight)``, both ``(T,)`` float32.
    :raises ValueError: inputs not 1-D, not boolean, of different lengths, or bad hyperparameters.
    """
    p = _as_flags(is_expert, "is_expert")
    d = _as_flags(is_success, "is_success")
    if p.shape != d.shape:
        raise ValueError(f"is_expert and is_success must have equal lengths, got {p.size} and {d.size}")
    if not 0.0 <= alpha <= 1.0 or not 0.0 <= beta <= 1.0:
        raise ValueError(f"alpha and beta must lie in [0, 1], got alpha={alpha}, beta={beta}")
    if eps < 0.0:
        raise ValueError(f"eps must be non-negative, got {eps}")

    T = p.size
    if T == 0:
        return np.zeros(0, np.float32), np.zeros(0, np.float32)

    k = float(d.any())
    pk = p.astype(np.float64) * k  # "ensure good expert actions": experts count only if k
    dd = d.astype(np.float64)

    # Positive part: a backward max-carry. The eps cut makes it non-linear, so a loop over the
    # episode's steps (not over a batch) is the clearest exact form.
    m_pos = np.empty(T, np.float64)
    carry = pk[-1]
    for t in range(T - 1, -1, -1):
        carry = max(alpha * carry, dd[t])
        if carry < eps:
            carry = 0.0
        m_pos[t] = carry
    refresh = np.clip(pk + m_pos, 0.0, 1.0)

    # Negative part: -1 at the last step, times beta per step backwards; failed episodes only.
    neg = -(beta ** np.arange(T - 1, -1, -1, dtype=np.float64)) * (1.0 - k)

    rho = np.zeros(T, np.float64)
    rho[1:] = np.clip(refresh[:-1] + neg[1:], -1.0, 1.0)
    return rho.astype(np.float32), refresh.astype(np.float32)
