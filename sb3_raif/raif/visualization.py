"""Pictures of what the world model and CRSPP have learnt: open-loop predictions and goal images.

* :func:`open_loop_prediction`: the world model filters the first ``context`` frames of a replayed
  sequence (posterior), then predicts the rest from the recorded actions alone (prior), decoded
  beside the real frames and their difference: DreamerV3's and the authors' ``openl`` report.
* :func:`preferred_images`: CRSPP's preferred states for a sequence of observations, decoded by the
  world model's decoder (the paper's Figure 3). ``mode="posterior"`` decodes the CRSPP posterior
  mode of every observation (one goal per time step); ``mode="ahead"`` the preference rollout
  (eq. 7-8) ``horizon`` steps ahead of every observation's posterior, the state the behaviour
  objective pulls the imagined trajectory towards at the horizon; ``mode="open_loop"`` decodes the
  posterior over ``context`` steps and then the action-free preference rollout from there, as the
  authors' ``openl_pref`` report does.
* :func:`prediction_video` and :func:`image_strip` lay those out for TensorBoard and PNG files.

All functions take a :class:`~sb3_raif.raif.policies.RAIFPolicy` and run without gradients in eval
mode; images are ``uint8`` and height-width-channel (HWC), as environments give them.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch as th

from sb3_raif.raif.preference import class_agreement, cosine_to_target, require_crspp

PREFERENCE_MODES = ("posterior", "ahead", "open_loop")


def _to_hwc_uint8(world_model: Any, images: th.Tensor) -> np.ndarray:
    """Decoder output ``(..., C, H, W)`` in ``[-1, 1]`` to ``(..., H, W, C)`` uint8 numpy."""
    out = world_model.images_to_uint8(images)
    return out.movedim(-3, -1).cpu().numpy()


def frames_hwc(frames: th.Tensor) -> np.ndarray:
    """Stored frames ``(..., C, H, W)`` uint8 (the buffer's layout) to ``(..., H, W, C)`` numpy."""
    return frames.movedim(-3, -1).to(th.uint8).cpu().numpy()


def difference_image(model: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``(model - truth) / 2`` shifted to mid-grey: 128 where the prediction is exact.

    :param model: uint8 images
    :param truth: uint8 images of the same shape
    :return: uint8 images of that shape
    """
    diff = (model.astype(np.int16) - truth.astype(np.int16)) / 2.0 + 128.0
    return np.clip(np.round(diff), 0, 255).astype(np.uint8)


def _check_context(context: int, length: int) -> None:
    if not isinstance(context, (int, np.integer)) or not 0 < context < length:
        raise ValueError(
            f"context must be an int with 0 < context < sequence length {length}, got {context!r}"
        )


@th.no_grad()
def open_loop_prediction(
    policy: Any,
    obs: th.Tensor | Mapping[str, th.Tensor],
    action: th.Tensor,
    is_first: th.Tensor,
    context: int = 5,
) -> dict[str, dict[str, np.ndarray]]:
    """Real frames, the world model's open-loop prediction and their difference, per camera.

    Steps ``0 .. context-1`` are the posterior (the model sees those frames), steps ``context ..
    T-1`` the prior driven by the recorded actions only (latent modes throughout, so the picture
    is deterministic). Episode starts inside the predicted part are not reset: the prediction shows
    what the model believes would follow, as in the authors' report.

    :param policy: a RAIFPolicy
    :param obs: ``(B, T, C, H, W)`` uint8 frames in the replay buffer's layout, or a dict of them
        (vector entries are filtered but not drawn)
    :param action: ``(B, T, A)``, row ``t`` the action that led to ``o_t`` (the buffer's layout)
    :param is_first: ``(B, T)`` episode-start flags
    :param context: frames the model filters before it predicts
    :return: ``{camera: {"truth", "model", "error": (B, T, H, W, 3) uint8}}``
    """
    world_model = policy.world_model
    length = action.shape[1]
    _check_context(context, length)
    policy.set_training_mode(False)
    inputs = world_model.preprocess(obs)
    embed = world_model.encode_obs(obs)
    post, _ = world_model.rssm.observe(
        embed[:, :context], action[:, :context], is_first[:, :context], sample=False
    )
    start = {key: value[:, -1] for key, value in post.items()}
    prior = world_model.rssm.imagine(action[:, context:], start, sample=False)
    states = {key: th.cat([post[key], prior[key]], dim=1) for key in post}
    decoded = world_model.decode(states)
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in world_model.image_keys:
        truth = frames_hwc(inputs[key])
        model = _to_hwc_uint8(world_model, decoded[key])
        out[key] = {"truth": truth, "model": model, "error": difference_image(model, truth)}
    return out


@th.no_grad()
def preferred_images(
    policy: Any,
    obs: th.Tensor | Mapping[str, th.Tensor],
    is_first: th.Tensor,
    mode: str = "posterior",
    context: int = 5,
    horizon: int = 8,
    decoder: str = "auto",
) -> dict[str, np.ndarray]:
    """CRSPP's goal images for one observed sequence (the paper's Figure 3), per camera.

    :param policy: a RAIFPolicy built with CRSPP
    :param obs: ``(T, C, H, W)`` uint8 frames (the model's layout), or a dict of them
    :param is_first: ``(T,)`` episode-start flags (``is_first[0]`` should be 1)
    :param mode: ``"posterior"``: the CRSPP posterior mode of every observation; ``"ahead"``: from
        every posterior, ``horizon`` preference-rollout steps (eq. 7-8, modes), the last decoded;
        ``"open_loop"``: the posterior over ``context`` steps, then the preference rollout
    :param context: steps filtered before the rollout (``"open_loop"`` only)
    :param horizon: rollout steps (``"ahead"`` only; the agent's ``imagination_horizon`` is the
        horizon its behaviour objective looks)
    :param decoder: which decoder renders the states (:func:`preference_decoder`)
    :return: ``{camera: (T, H, W, 3) uint8}``
    """
    if mode not in PREFERENCE_MODES:
        raise ValueError(f"mode must be one of {PREFERENCE_MODES}, got {mode!r}")
    crspp = require_crspp(policy, "preferred images need")
    render = preference_decoder(policy, decoder)
    world_model = policy.world_model
    policy.set_training_mode(False)
    embed = world_model.encode_obs(obs)[None]  # (1, T, E)
    length = embed.shape[1]
    if mode == "posterior":
        feat = crspp.preferred_feat(embed, is_first[None])[0]
    elif mode == "ahead":
        if not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        post, _ = crspp.observe(embed, is_first[None], sample=False)
        start = {key: value[0] for key, value in post.items()}  # (T, ...): every step a start
        feat = crspp.get_feat(crspp.imagine(start, int(horizon), sample=False))[-1]
    else:
        _check_context(context, length)
        post, _ = crspp.observe(embed[:, :context], is_first[None, :context], sample=False)
        start = {key: value[:, -1] for key, value in post.items()}
        rollout = crspp.imagine(start, length - context, sample=False)  # (L-c+1, 1, ...), start first
        feat = th.cat([crspp.get_feat(post)[0], crspp.get_feat(rollout)[1:, 0]], dim=0)
    decoded = render(feat)
    return {key: _to_hwc_uint8(world_model, decoded[key]) for key in world_model.image_keys}


#: Values of the ``decoder`` argument of the goal-image functions.
DECODERS = ("auto", "preference", "world_model")


def preference_decoder(policy: Any, decoder: str = "auto") -> Any:
    """The decoder that renders CRSPP's states: ``"preference"``, the auxiliary preference decoder
    (on by default with CRSPP, ``policy_kwargs=dict(preference_decoder=...)``; trained on CRSPP's
    own features);
    ``"world_model"``, the world model's decoder (trained on the world model's features); ``"auto"``,
    the auxiliary one where the policy has it, else the world model's.

    :raises ValueError: for another value, or ``"preference"`` on a policy without the decoder
    """
    if decoder not in DECODERS:
        raise ValueError(f"decoder must be one of {DECODERS}, got {decoder!r}")
    auxiliary = getattr(policy, "preference_decoder", None)
    if decoder == "preference" and auxiliary is None:
        raise ValueError(
            "decoder='preference' needs the auxiliary preference decoder: this model was built without "
            "it (it needs use_crspp=True; policy_kwargs=dict(preference_decoder=True) turns it on)"
        )
    if decoder == "world_model" or auxiliary is None:
        return policy.world_model.decoder
    return auxiliary


@th.no_grad()
def preference_alignment(
    policy: Any,
    obs: th.Tensor | Mapping[str, th.Tensor],
    action: th.Tensor,
    is_first: th.Tensor,
) -> dict[str, float]:
    """How close CRSPP's posterior of each observation is to the world model's (modes), and what
    that costs the decoded picture: why a goal image shows the scene but not the object.

    The decoder reads ``concat(deter, one-hot stoch)``; eq. 5 pulls CRSPP's feature towards the
    world model's by its cosine, which a close ``deter`` alone already makes large while the
    categorical classes, where the decoder places small objects, still differ.

    :param policy: a RAIFPolicy built with CRSPP
    :param obs: ``(T, C, H, W)`` uint8 frames (the model's layout), or a dict of them
    :param action: ``(T, A)``, row ``t`` the action that led to ``o_t`` (zeros at a reset)
    :param is_first: ``(T,)`` episode-start flags
    :return: means over the ``T`` steps: ``feature_cosine`` (eq. 5's cosine), ``deter_cosine``,
        ``stoch_agreement`` (fraction of categoricals with the world model's class), ``chance``
        (``1 / classes``, the agreement of unrelated codes), ``reconstruction_mse`` (world-model
        posterior decoded vs the frames), ``preference_mse`` (CRSPP posterior through the world
        model's decoder vs the frames) and, where the policy has the auxiliary preference
        decoder, ``preference_decoder_mse`` (CRSPP posterior through it), all over pixels in
        ``[0, 1]`` and all cameras
    """
    crspp = require_crspp(policy, "preference alignment needs")
    world_model = policy.world_model
    policy.set_training_mode(False)
    inputs = world_model.preprocess(obs)
    embed = world_model.encode_obs(obs)[None]
    post, _ = world_model.rssm.observe(embed, action[None], is_first[None], sample=False)
    pref, _ = crspp.observe(embed, is_first[None], sample=False)
    feat, pref_feat = world_model.get_feat(post)[0], crspp.get_feat(pref)[0]
    deter = post["deter"].shape[-1]
    stats = {
        "feature_cosine": cosine_to_target(pref_feat, feat).mean(),
        "deter_cosine": cosine_to_target(pref_feat[:, :deter], feat[:, :deter]).mean(),
        "stoch_agreement": class_agreement(pref, post),
    }
    renders = [
        ("reconstruction_mse", feat, world_model.decoder),
        ("preference_mse", pref_feat, world_model.decoder),
    ]
    if getattr(policy, "preference_decoder", None) is not None:
        renders.append(("preference_decoder_mse", pref_feat, policy.preference_decoder))
    errors: dict[str, list[th.Tensor]] = {name: [] for name, _, _ in renders}
    for name, states, render in renders:
        decoded = render(states)
        for key in world_model.image_keys:
            image = world_model.images_to_uint8(decoded[key]).float() / 255.0
            errors[name].append(((image - inputs[key].float() / 255.0) ** 2).mean())
    out = {key: float(value) for key, value in stats.items()}
    out["chance"] = 1.0 / float(post["stoch"].shape[-1])
    out.update({key: float(th.stack(values).mean()) for key, values in errors.items()})
    return out


def prediction_video(parts: Mapping[str, np.ndarray], max_sequences: int | None = None) -> np.ndarray:
    """One video of an :func:`open_loop_prediction` camera: truth / model / error stacked vertically,
    sequences side by side.

    :param parts: ``{"truth", "model", "error": (B, T, H, W, 3) uint8}``
    :param max_sequences: draw at most this many of the ``B`` sequences
    :return: ``(T, 3, 3H, B W)`` uint8, the frame layout of SB3's ``Video`` (add a leading batch dim)
    """
    rows = [parts[name][:max_sequences] for name in ("truth", "model", "error")]
    stacked = np.concatenate(rows, axis=2)  # (B, T, 3H, W, 3)
    wide = np.concatenate(list(stacked), axis=2)  # (T, 3H, B W, 3)
    return np.ascontiguousarray(wide.transpose(0, 3, 1, 2))


def image_strip(
    rows: list[np.ndarray], frames: int = 10, scale: int = 1, index: np.ndarray | None = None
) -> np.ndarray:
    """Rows of image sequences as one picture: ``frames`` evenly spaced time steps, left to right.

    :param rows: sequences ``(T, H, W, 3)`` uint8 of one length ``T``, drawn top to bottom
    :param frames: columns (at most ``T``)
    :param scale: nearest-neighbour upscaling factor
    :param index: explicit time steps to draw instead of evenly spaced ones
    :return: ``(len(rows) H scale, columns W scale, 3)`` uint8
    """
    if not rows:
        raise ValueError("image_strip needs at least one row")
    length = len(rows[0])
    if any(len(row) != length for row in rows):
        raise ValueError(f"all rows must have the same length, got {[len(row) for row in rows]}")
    if index is None:
        index = np.linspace(0, length - 1, min(frames, length)).round().astype(int)
    picture = np.concatenate([np.concatenate([row[i] for i in index], axis=1) for row in rows], axis=0)
    if scale > 1:
        picture = picture.repeat(scale, axis=0).repeat(scale, axis=1)
    return np.ascontiguousarray(picture)
