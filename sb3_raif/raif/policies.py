"""The R-AIF policy: world model, actor and critic, their optimisers, and recurrent acting.

Policy aliases (``RAIF("MultiCamPolicy", env)``):

* ``MultiCamPolicy``: a Dict of camera images (concatenated along channels before the encoder) with
  optional vector entries; a single image Box is taken as one camera.
* ``CnnPolicy``: one image Box.
* ``MlpPolicy``: one vector Box.

Acting is recurrent: the policy keeps the RSSM state ``(deter, stoch)`` and the previous action per
env, as :meth:`predict` returns and takes them (the way ``RecurrentPPO`` passes its LSTM states).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule

from sb3_raif.common.buffers import SequenceSamples
from sb3_raif.common.presets import Preset, get_preset
from sb3_raif.raif.behavior import Behavior
from sb3_raif.raif.world_model import (
    WorldModel,
    detach_states,
    flatten_states,
    observation_shapes_from_space,
)


class RAIFState(NamedTuple):
    """Recurrent state of the acting policy, one row per env (numpy, as ``predict`` returns it).

    :param deter: GRU state ``(n_envs, deter)``
    :param stoch: one-hot latent ``(n_envs, stoch, classes)``
    :param action: previous action in ``[-1, 1]`` ``(n_envs, action_dim)``
    """

    deter: np.ndarray
    stoch: np.ndarray
    action: np.ndarray


class RAIFPolicy(BasePolicy):
    """World model (RSSM), actor and critic of R-AIF, with the optimisers that train them.

    :param observation_space: observation space (images CHW uint8, as SB3's ``VecTransposeImage`` gives)
    :param action_space: a Box action space
    :param lr_schedule: world-model learning rate schedule (SB3's ``learning_rate``)
    :param preset: size preset name (``debug``, ``tiny``, ``small``, ``medium``, ``large``) or a Preset;
        it also holds the actor/critic learning rates, Adam epsilons and gradient clips
    :param optimizer_class: optimiser class (Adam)
    :param optimizer_kwargs: extra optimiser arguments
    :param preset_overrides: any :class:`~sb3_raif.common.presets.Preset` field, e.g. ``deter=256``
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        lr_schedule: Schedule,
        preset: str | Preset = "tiny",
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        **preset_overrides: Any,
    ):
        if not isinstance(action_space, spaces.Box):
            raise ValueError(
                f"RAIF needs a continuous Box action space, got {action_space}; discrete actions are not "
                "supported (wrap the env to expose a Box action space)"
            )
        super().__init__(
            observation_space,
            action_space,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            normalize_images=False,
            squash_output=True,
        )
        self._check_observation_space(observation_space)
        self.preset = get_preset(preset, **preset_overrides)
        self.action_dim = int(np.prod(action_space.shape))
        self._build(lr_schedule)

    # Aliases narrow this in their own check.
    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        observation_shapes_from_space(observation_space)

    def _build(self, lr_schedule: Schedule) -> None:
        p = self.preset
        shapes = observation_shapes_from_space(self.observation_space)
        self.world_model = WorldModel(shapes, self.action_dim, p)
        self.behavior = Behavior(p, feat_dim=self.world_model.feat_dim, action_dim=self.action_dim)
        kwargs = dict(self.optimizer_kwargs or {})
        self.world_model_optimizer = self.optimizer_class(
            self.world_model.parameters(), lr=lr_schedule(1), eps=p.model_eps, **kwargs
        )
        self.actor_optimizer = self.optimizer_class(
            self.behavior.actor_parameters(), lr=p.actor_lr, eps=p.actor_eps, **kwargs
        )
        self.critic_optimizer = self.optimizer_class(
            self.behavior.critic_parameters(), lr=p.critic_lr, eps=p.critic_eps, **kwargs
        )

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(preset=self.preset)
        return data

    # -------------------------------------------------------------- training
    def train_world_model(self, samples: SequenceSamples) -> tuple[dict[str, th.Tensor], dict[str, float]]:
        """One world-model step on a ``B x T`` batch (eq. 4); returns the detached posterior and metrics."""
        loss, post, metrics = self.world_model.loss(samples)
        self.world_model_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = th.nn.utils.clip_grad_norm_(self.world_model.parameters(), self.preset.model_clip)
        self.world_model_optimizer.step()
        metrics["world_model/grad_norm"] = float(norm)
        return detach_states(post), metrics

    def train_behavior(
        self, start_states: dict[str, th.Tensor], samples: SequenceSamples, train_actor: bool = True
    ) -> tuple[dict[str, float], dict[str, th.Tensor]]:
        """Imagine from every posterior state of the batch and step critic (and actor) (eq. 6-10).

        :param start_states: posterior states ``(B, T, ...)`` of the world-model step (detached)
        :param samples: the batch they came from (its continue flags weight the start states)
        :param train_actor: step the actor too
        :return: metrics and the imagined trajectory
        """
        p = self.preset
        start = flatten_states(start_states)
        actor_loss, critic_loss, metrics, traj = self.behavior.losses(
            self.world_model, start, start_cont=samples.cont.reshape(-1)
        )
        self.critic_optimizer.zero_grad(set_to_none=True)
        if train_actor:
            self.actor_optimizer.zero_grad(set_to_none=True)
            (actor_loss + critic_loss).backward()
            actor_norm = th.nn.utils.clip_grad_norm_(self.behavior.actor_parameters(), p.actor_clip)
            self.actor_optimizer.step()
            metrics["behavior/actor_grad_norm"] = float(actor_norm)
        else:
            critic_loss.backward()
        critic_norm = th.nn.utils.clip_grad_norm_(self.behavior.critic_parameters(), p.critic_clip)
        self.critic_optimizer.step()
        metrics["behavior/critic_grad_norm"] = float(critic_norm)
        return metrics, traj

    # ------------------------------------------------------------------ acting
    def initial_state(self, n_envs: int) -> RAIFState:
        """The recurrent state of ``n_envs`` fresh episodes (zeros; the RSSM resets at ``is_first``)."""
        p = self.preset
        return RAIFState(
            np.zeros((n_envs, p.deter), np.float32),
            np.zeros((n_envs, p.stoch, p.classes), np.float32),
            np.zeros((n_envs, self.action_dim), np.float32),
        )

    @th.no_grad()
    def act(
        self,
        obs: PyTorchObs,
        state: RAIFState,
        episode_start: np.ndarray,
        deterministic: bool = False,
    ) -> tuple[th.Tensor, RAIFState]:
        """One recurrent step: filter the observation into the latent state and pick an action.

        :param obs: a batch of observations as tensors (images uint8 CHW)
        :param state: the state returned by the previous call (or :meth:`initial_state`)
        :param episode_start: ``(n,)`` bool, the observation starts a new episode (state is reset)
        :param deterministic: posterior mode and actor mode instead of samples
        :return: actions in ``[-1, 1]`` and the new state
        """
        device = self.device
        prev = {
            "deter": th.as_tensor(state.deter, device=device),
            "stoch": th.as_tensor(state.stoch, device=device),
        }
        prev_action = th.as_tensor(state.action, device=device)
        is_first = th.as_tensor(np.asarray(episode_start, dtype=np.float32), device=device)
        embed = self.world_model.encode_obs(obs)
        post, _ = self.world_model.rssm.obs_step(prev, prev_action, embed, is_first, sample=not deterministic)
        feat = self.world_model.rssm.get_feat(post)
        dist = self.behavior.actor(feat)
        action = dist.mode() if deterministic else dist.sample()
        new_state = RAIFState(
            post["deter"].cpu().numpy(), post["stoch"].cpu().numpy(), action.cpu().numpy().astype(np.float32)
        )
        return action, new_state

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: RAIFState | tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, RAIFState]:
        """Get actions and the next recurrent state (as ``RecurrentPPO``'s policy does).

        :param observation: one observation or a batch (one per env)
        :param state: the previous state; ``None`` starts fresh episodes
        :param episode_start: ``(n,)`` bool; where true the state is reset. Default: true when
            ``state`` is None, false otherwise
        :param deterministic: use the posterior and actor modes
        :return: actions in the action space's bounds and the next state
        """
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        n = self._batch_size(obs_tensor)
        if state is None:
            state = self.initial_state(n)
            starts = np.ones(n, dtype=bool) if episode_start is None else np.asarray(episode_start, bool)
        else:
            state = RAIFState(*state)
            starts = np.zeros(n, dtype=bool) if episode_start is None else np.asarray(episode_start, bool)
            if state.deter.shape[0] != n:
                raise ValueError(
                    f"state is for {state.deter.shape[0]} envs but the observation batch has {n}"
                )
        action, new_state = self.act(obs_tensor, state, starts, deterministic)
        actions = self.unscale_action(action.cpu().numpy())
        actions = np.clip(actions, self.action_space.low, self.action_space.high)
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, new_state

    @staticmethod
    def _batch_size(obs: PyTorchObs) -> int:
        if isinstance(obs, dict):
            return next(iter(obs.values())).shape[0]
        return obs.shape[0]

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # SB3's stateless path: treat every call as an episode start.
        n = self._batch_size(observation)
        action, _ = self.act(observation, self.initial_state(n), np.ones(n, bool), deterministic)
        return action

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic)


class MultiCamPolicy(RAIFPolicy):
    """RAIF policy for a Dict of camera images (plus optional vectors), or one image Box."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if isinstance(observation_space, spaces.Box) and not is_image_space(
            observation_space, check_channels=False
        ):
            raise ValueError(
                "MultiCamPolicy expects a Dict of camera images (uint8 HxWx3) or one image Box, got "
                f"{observation_space}; use MlpPolicy for vector observations"
            )
        super()._check_observation_space(observation_space)


class CnnPolicy(RAIFPolicy):
    """RAIF policy for one image Box (uint8 HxWxC)."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if not (
            isinstance(observation_space, spaces.Box)
            and is_image_space(observation_space, check_channels=False)
        ):
            raise ValueError(
                f"CnnPolicy expects one uint8 image Box, got {observation_space}; use MultiCamPolicy for a "
                "Dict of cameras and MlpPolicy for vectors"
            )
        super()._check_observation_space(observation_space)


class MlpPolicy(RAIFPolicy):
    """RAIF policy for one vector Box."""

    def _check_observation_space(self, observation_space: spaces.Space) -> None:
        if not (isinstance(observation_space, spaces.Box) and len(observation_space.shape) == 1):
            raise ValueError(
                f"MlpPolicy expects a 1-D vector Box, got {observation_space}; use CnnPolicy or "
                "MultiCamPolicy for images"
            )
        super()._check_observation_space(observation_space)
