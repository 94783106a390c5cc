"""A diagnosis of blank goal images: fit CRSPP alone on a model's seed data, the rest frozen.

The goal images of the paper's Figure 3 are CRSPP states decoded by the world model's decoder,
which places small objects (the car, a gripper) through the categorical classes of the state.
Eq. 5 aligns CRSPP's states with the world model's through a cosine over ``concat(deter, one-hot
stoch)``, and a close ``deter`` alone already makes that cosine about 0.5; at small budgets
CRSPP's classes can still be unrelated to the world model's (agreement at chance, ``1 / classes``)
and the decoded goals show the scene without the object (docs/pictures.md).

:func:`fit_preferences` tells under-training from a broken picture: it trains only CRSPP, with
eq. 5's own loss and its own Adam, on windows of the positive buffer filled from the model's seed
data (every step of an expert's successful episode has ``rho = 1``), world model frozen, and
reports :func:`~sb3_raif.raif.visualization.preference_alignment`-style numbers on the way. It
changes the model's CRSPP weights in memory (save it only under another name); it is not part of
the agent's training (the paper has no such step).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th

from sb3_raif.raif.preference import require_crspp

__all__ = ["fit_preferences"]


def fit_preferences(
    model: Any,
    updates: int,
    batch_size: int | None = None,
    sequence_length: int | None = None,
    learning_rate: float = 1e-4,
    seed: int = 0,
    log_every: int = 0,
    log=print,
) -> list[dict[str, float]]:
    """Train the CRSPP of a RAIF alone (eq. 5) on its seed data for ``updates`` Adam steps.

    :param model: a RAIF with CRSPP and ``expert_data`` (its seed dataset must be in local Minari
        storage); a loaded model's empty buffer is filled with the seed data first
    :param updates: optimiser steps (>= 1)
    :param batch_size: windows per batch (default: the model's)
    :param sequence_length: window length (default: the model's)
    :param learning_rate: Adam learning rate (the world model's default, 1e-4)
    :param seed: seed of the window sampling
    :param log_every: log a line every this many updates (0: never)
    :param log: where the lines go
    :return: per logged update (and the last): ``update``, ``similarity`` (eq. 5's cosine on the
        positive steps) and ``stoch_agreement``
    :raises ValueError: no CRSPP, no seed data, or ``updates < 1``
    """
    policy = model.policy
    crspp = require_crspp(policy, "fit_preferences needs")
    if updates < 1:
        raise ValueError(f"updates must be >= 1, got {updates}")
    buffer = model.replay_buffer
    source = getattr(buffer, "positive", buffer)
    batch = int(batch_size or model.batch_size)
    length = int(sequence_length or model.sequence_length)
    if source.size() == 0:
        if not model.expert_data:
            raise ValueError("fit_preferences needs seed data: this model was built without expert_data")
        model.load_expert_data(model.expert_data)
    if source.n_valid_windows(length) == 0:
        raise ValueError(f"the seed data has no window of {length} steps: pass a shorter sequence_length")
    world_model = policy.world_model
    policy.set_training_mode(True)
    optimizer = th.optim.Adam(crspp.parameters(), lr=learning_rate, eps=policy.preset.model_eps)
    rng = np.random.default_rng(seed)
    history: list[dict[str, float]] = []
    for update in range(1, updates + 1):
        samples = source.sample(batch, length, rng=rng)
        with th.no_grad():
            embed = world_model.encode_obs(samples.obs)
            post, _ = world_model.rssm.observe(embed, samples.action, samples.is_first)
        loss, _, metrics = crspp.loss(embed, samples.is_first, post, samples.extras["rho"])
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if (log_every and update % log_every == 0) or update == updates:
            row = {
                "update": float(update),
                "similarity": metrics["crspp/similarity_pos"],
                "stoch_agreement": metrics["crspp/stoch_agreement"],
            }
            history.append(row)
            if log_every:
                log(
                    f"CRSPP fit {update}/{updates}: similarity {row['similarity']:.3f}, "
                    f"stoch agreement {row['stoch_agreement']:.3f}"
                )
    policy.set_training_mode(False)
    return history
