"""Callbacks that RAIF wires into ``learn()``.

:class:`ImaginationCallback` is the imagination phase of Algorithm 2 (behaviour learning from
world-model states) as an SB3 callback: after every world-model update, ``RAIF.train`` hands it the
posterior states of the batch, and by default it trains actor and critic on rollouts imagined from
them. ``learn()`` installs one beside the user's callbacks unless the user passes their own instance
(or a subclass), which then replaces it, e.g. to change its schedule, freeze the actor or record the
imagined rollouts.
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3.common.callbacks import BaseCallback


class ImaginationCallback(BaseCallback):
    """Runs the imagination phase after world-model updates.

    Order within one update of ``RAIF.train``: (1) sample a ``B x T`` batch, (2) world-model step on
    it, (3) ``on_imagination(posterior, batch)`` here: imagine ``H`` steps from every posterior state
    and step actor and critic, (4) update the slow critic.

    :param every: run the phase on every ``every``-th world-model update (1: each one)
    :param train_actor: step the actor (``False`` freezes it; the critic still learns)
    :param record: keep the last imagined rollout (detached, on CPU) in :attr:`last_rollout`
    :param verbose: verbosity
    """

    def __init__(self, every: int = 1, train_actor: bool = True, record: bool = False, verbose: int = 0):
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = every
        self.train_actor = train_actor
        self.record = record
        self.n_imaginations = 0
        self.last_rollout: dict[str, th.Tensor] | None = None

    def on_imagination(self, start_states: dict[str, th.Tensor], samples: Any) -> dict[str, float]:
        """Called by ``RAIF.train`` after each world-model update; returns metrics to log."""
        self.n_imaginations += 1
        return self._on_imagination(start_states, samples)

    def _on_imagination(self, start_states: dict[str, th.Tensor], samples: Any) -> dict[str, float]:
        if (self.n_imaginations - 1) % self.every:
            return {}
        metrics, rollout = self.model.policy.train_behavior(
            start_states, samples, train_actor=self.train_actor
        )
        if self.record:
            self.last_rollout = {k: v.detach().cpu() for k, v in rollout.items() if isinstance(v, th.Tensor)}
        return metrics

    def _on_step(self) -> bool:
        return True
