"""Prior self-revision (appendix C, Algorithm 1 of the paper): preference rates of one episode.

Pure numpy (no torch): :func:`preference_rates` computes the rates of one episode and
:func:`label_episode` writes them into the episode's buffer rows when it ends (the episode-end
callback and the seed-data loader call it).

Indexing. An episode of T env steps has observations ``o_0 .. o_{T-1}`` on which actions
``a_0 .. a_{T-1}`` were taken; ``is_expert[t]`` flags ``a_t`` and ``is_success[t]`` is the
``info["is_success"]`` returned by step t, i.e. it describes the observation ``o_{t+1}`` that
``a_t`` led to. Hence the two outputs are offset by one:

* ``refresh_weight[t]`` belongs to action ``a_t`` (soft mask of the actor-refresh term, eq. 10);
* ``rho[t]`` belongs to observation ``o_t`` (scale of the CRSPP contrastive loss, eq. 5), so the
  positive rate of ``a_{t-1}`` lands on ``o_t``, the state it reached, and ``rho[0] = 0``
  (Algorithm 1: "first state is neutral").

Expert steps and the negative part (why no expert mask is applied). Algorithm 1 has the line
``m^- <- m^- * (1 - p)`` ("no negative rate in expert steps"), but its first line already
replaced ``p`` by ``p * k``. In a failed episode ``k = 0``, so ``p * k = 0`` and ``(1 - p) = 1``
for every step; in a successful episode ``m^-`` is zeroed anyway by ``(1 - k)``. The expert mask
is therefore a no-op in Algorithm 1 as written (and in the authors' code): expert steps of a
failed episode do get the negative rate. We follow Algorithm 1 and apply no separate expert mask.
Algorithm 1 also clips ``rho`` to ``[0, 1]``, which would erase the negative part its own text
asks for; we clip to ``[-1, 1]``, the range stated in appendix C and used by the authors' code.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

__all__ = ["label_episode", "preference_rates"]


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
    * ``neg[t] = -beta ** (T - t)`` if ``k`` is false, else 0: Algorithm 1's negative carry starts
      at ``-1`` on the episode's final observation ``o_T`` (which :func:`label_episode
      <sb3_raif.raif.self_revision.label_episode>` stores) and decays by ``beta`` per step back,
      so ``o_{T-1}`` gets ``-beta``;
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

    # Negative part: -1 on the final observation o_T (not in these T rows), times beta per step
    # backwards, so o_t gets -beta ** (T - t); failed episodes only.
    neg = -(beta ** np.arange(T, 0, -1, dtype=np.float64)) * (1.0 - k)

    rho = np.zeros(T, np.float64)
    rho[1:] = np.clip(refresh[:-1] + neg[1:], -1.0, 1.0)
    return rho.astype(np.float32), refresh.astype(np.float32)


def label_episode(
    buffer: Any,
    env_index: int,
    rows: np.ndarray,
    alpha: float = 0.4,
    beta: float = 0.3,
    eps: float = 1e-3,
) -> bool:
    """Write the self-revision labels of one stored episode into its rows; return whether it succeeded.

    The episode's ``T + 1`` rows hold observations ``o_0 .. o_T`` and the ``T`` actions between
    them: ``is_expert`` sits on the row where the action was taken, ``is_success`` on the row the
    step reached. :func:`preference_rates` gives ``rho`` for ``o_0 .. o_{T-1}`` and a refresh weight
    per action; the final observation ``o_T`` is where Algorithm 1 starts both carries:
    ``rho_T = refresh_weight[T-1]`` in a successful episode (the goal state itself is preferred)
    and ``-1`` in a failed one (``o_{T-1}`` then has ``-beta``). No action is taken at ``o_T``, so
    its refresh weight is 0.

    :param buffer: any buffer with ``get_extra(env_index, rows, key)`` and
        ``set_extra(env_index, rows, key, values)`` over the extras ``rho``, ``refresh_weight``,
        ``is_expert`` and ``is_success``
    :param env_index: the env whose ring holds the episode
    :param rows: its ring rows, oldest first
    :param alpha: success discount (0.4)
    :param beta: failure decay (0.3)
    :param eps: positive-carry cut (1e-3)
    :return: True when the episode has a success step
    """
    if len(rows) < 2:
        return False
    is_success = buffer.get_extra(env_index, rows[1:], "is_success") > 0.5
    is_expert = buffer.get_extra(env_index, rows[:-1], "is_expert") > 0.5
    rho, weight = preference_rates(is_expert, is_success, alpha=alpha, beta=beta, eps=eps)
    success = bool(is_success.any())
    final_rho = weight[-1] if success else -1.0
    buffer.set_extra(env_index, rows, "rho", np.append(rho, final_rho))
    buffer.set_extra(env_index, rows, "refresh_weight", np.append(weight, 0.0))
    return success
