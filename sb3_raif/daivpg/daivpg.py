"""DAIVPG: the deep-active-inference baseline of R-AIF's paper after Millidge (2020)."""

from __future__ import annotations

from typing import Any, ClassVar

from stable_baselines3.common.policies import BasePolicy

from sb3_raif.daivpg.efe import check_efe_arguments
from sb3_raif.daivpg.policies import EFECnnPolicy, EFEMlpPolicy, EFEMultiCamPolicy, EFEPolicy
from sb3_raif.raif.raif import RAIF

__all__ = ["DAIVPG"]

#: R-AIF's parts, which the expected-free-energy baselines do not have.
RAIF_PARTS = ("use_crspp", "use_ig", "use_actor_refresh", "use_positive_buffer")


class DAIVPG(RAIF):
    """DAIVPG-G: "Deep active inference as variational policy gradients" (Millidge, 2020,
    https://arxiv.org/abs/1907.03876) generalised to pixel, continuous-action, sparse-reward tasks
    as R-AIF's paper compares against it (Nguyen et al., https://arxiv.org/abs/2409.14216,
    section 4: "DAIVPG-G").

    An expected-free-energy value ``G(s, a)`` learns by temporal differences on replayed
    transitions of the world model's posterior states, each step costing the negative reward minus
    the epistemic value (the transition model's prediction error at the next state, by default
    ``KL[q(s' | h', o') || p(s' | h')]``), and a Gaussian policy follows ``softmax(-efe_precision *
    G)`` (:mod:`sb3_raif.daivpg.efe`). The world model (RSSM, eq. 3-4), the replay, the seed data,
    acting, saving and logging are :class:`~sb3_raif.raif.raif.RAIF`'s; there is no imagination, no
    CRSPP, no information-gain ensemble, no actor refresh and no positive buffer.

    :param policy: ``"MultiCamPolicy"``, ``"CnnPolicy"``, ``"MlpPolicy"`` or an
        :class:`~sb3_raif.daivpg.policies.EFEPolicy` subclass
    :param env: the environment (a gymnasium env, VecEnv or registered id)
    :param efe_precision: the policy's precision ``gamma`` on ``G`` (1: the softmax of ``-G``, as
        Millidge's policy)
    :param epistemic: ``"kl"`` (the posterior's KL from the transition prior) or
        ``"squared_error"`` (of their class probabilities)
    :param epistemic_scale: weight of the epistemic value in a step's cost ``-r - epistemic_scale *
        e`` (1: a bonus, as Millidge's value adds the prediction error to the reward)
    :param actor_lr: the policy's learning rate (1e-3, Millidge's; RAIF's actor: 3e-5)
    :param critic_lr: the value ``G``'s learning rate (1e-3, Millidge's; RAIF's critic: 3e-5, too
        slow for a value that bootstraps from replayed steps alone, docs/daivpg.md)
    :param kwargs: RAIF's other arguments, by keyword (``learning_rate`` for the world model,
        ``gamma`` for ``G``'s bootstrap, ``train_ratio``, ``expert_data``, ...);
        ``imagination_horizon`` and ``gae_lambda`` are not used
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[misc]
        "MultiCamPolicy": EFEMultiCamPolicy,
        "CnnPolicy": EFECnnPolicy,
        "MlpPolicy": EFEMlpPolicy,
    }
    policy: EFEPolicy  # type: ignore[assignment]
    _policy_argument_sources: ClassVar[dict[str, str]] = {"discount": "gamma"}

    def __init__(
        self,
        policy: str | type[EFEPolicy],
        env: Any,
        *,
        efe_precision: float = 1.0,
        epistemic: str = "kl",
        epistemic_scale: float = 1.0,
        actor_lr: float = 1e-3,
        critic_lr: float = 1e-3,
        **kwargs: Any,
    ):
        parts = sorted(set(kwargs) & set(RAIF_PARTS))
        if parts:
            raise ValueError(f"{parts} switch R-AIF's parts; {type(self).__name__} has none of them")
        check_efe_arguments(efe_precision, epistemic)
        self.efe_precision = float(efe_precision)
        self.epistemic = epistemic
        self.epistemic_scale = float(epistemic_scale)
        super().__init__(
            policy,
            env,
            use_crspp=False,
            use_ig=False,
            use_actor_refresh=False,
            use_positive_buffer=False,
            actor_lr=actor_lr,
            critic_lr=critic_lr,
            **kwargs,
        )

    def _check_own_arguments(self) -> None:
        # R-AIF's parts are no arguments of this algorithm: RAIF's message ("pass DAIVPG(use_crspp=...)")
        # would point at one it refuses.
        parts = sorted(name for name in RAIF_PARTS if self.policy_kwargs.get(name))
        if parts:
            raise ValueError(f"{parts} switch R-AIF's parts; {type(self).__name__} has none of them")
        super()._check_own_arguments()

    def _policy_arguments(self) -> dict[str, Any]:
        arguments = super()._policy_arguments()
        arguments.update(
            efe_precision=self.efe_precision,
            epistemic=self.epistemic,
            epistemic_scale=self.epistemic_scale,
            discount=self.gamma,
        )
        return arguments
