"""Callbacks that RAIF wires into ``learn()``.

:class:`SelfRevisionCallback` labels every finished episode (Algorithm 1 of the appendix) when it
enters the replay: preference rates ``rho`` per observation and actor-refresh weights per action,
and copies episodes with a success step into the positive buffer M+.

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

from sb3_raif.raif.self_revision import label_episode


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
        policy: Any = self.model.policy  # a RAIFPolicy
        metrics, rollout = policy.train_behavior(start_states, samples, train_actor=self.train_actor)
        if self.record:
            self.last_rollout = {k: v.detach().cpu() for k, v in rollout.items() if isinstance(v, th.Tensor)}
        return metrics

    def _on_step(self) -> bool:
        return True


class SelfRevisionCallback(BaseCallback):
    """Labels each finished episode as it enters the replay and fills the positive buffer M+.

    SB3 calls ``on_rollout_end`` right after the env step has been stored (RAIF collects one step per
    rollout), so every episode that ended in that step, in any env of a VecEnv, is labelled at once.

    :param alpha: success discount of the self-revision (0.4)
    :param beta: failure decay (0.3)
    :param eps: positive-carry cut (1e-3)
    :param use_positive_buffer: copy episodes with a success step into M+
    :param verbose: verbosity
    """

    def __init__(
        self,
        alpha: float = 0.4,
        beta: float = 0.3,
        eps: float = 1e-3,
        use_positive_buffer: bool = True,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.alpha, self.beta, self.eps = alpha, beta, eps
        self.use_positive_buffer = use_positive_buffer
        self.episodes = 0
        self.successful_episodes = 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        model: Any = self.model  # a RAIF, with its sequence buffer
        buffer = model.replay_buffer
        for env_index, rows in buffer.finished_episodes:
            success = label_episode(buffer, env_index, rows, self.alpha, self.beta, self.eps)
            self.episodes += 1
            if success:
                self.successful_episodes += 1
                if self.use_positive_buffer:
                    buffer.add_positive(env_index, rows)
        # Labelled once: the list is only refreshed by the next add().
        buffer.finished_episodes = []
