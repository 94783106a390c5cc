"""The DreamerV3-style baseline: RAIF with every R-AIF part off."""

from __future__ import annotations

from typing import Any

from sb3_raif.raif.raif import RAIF


class Dreamer(RAIF):
    """DreamerV3-style agent (Hafner et al., 2023, https://arxiv.org/abs/2301.04104) as R-AIF's paper
    compares against it: :class:`~sb3_raif.raif.raif.RAIF` with CRSPP, the information gain, the actor
    refresh and the positive buffer all off, so the world model, imagination actor-critic, sequence
    replay and every other setting are exactly RAIF's. Seed data (``expert_data``) still enters the
    replay buffer, as in the paper's comparison.

    The four switches can still be passed (``Dreamer(..., use_ig=True)`` is DreamerV3 plus the IG
    ensemble); every other argument is :class:`~sb3_raif.raif.raif.RAIF`'s, by keyword.

    :param policy: as for RAIF
    :param env: as for RAIF
    :param use_crspp: the CRSPP prior preference (off)
    :param use_ig: the information-gain ensemble (off)
    :param use_actor_refresh: the actor-refresh term (off)
    :param use_positive_buffer: the positive replay buffer M+ (off)
    :param kwargs: RAIF's other arguments (keywords)
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        *,
        use_crspp: bool = False,
        use_ig: bool = False,
        use_actor_refresh: bool = False,
        use_positive_buffer: bool = False,
        **kwargs: Any,
    ):
        super().__init__(
            policy,
            env,
            use_crspp=use_crspp,
            use_ig=use_ig,
            use_actor_refresh=use_actor_refresh,
            use_positive_buffer=use_positive_buffer,
            **kwargs,
        )


__all__ = ["Dreamer"]
