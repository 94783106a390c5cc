"""Which draw makes a mountain-car agent's sampled play fail where its mode succeeds.

``predict(deterministic=False)`` draws two things at every step: the world model's posterior
latent ``s_t ~ q(s_t | h_t, o_t)`` and the action ``a_t ~ pi(a_t | s_t)``; ``deterministic=True``
takes the mode of both. This plays the same new resets (seeds 20,000 on) under the four
combinations, and with sampled actions and the latent drawn at the first step only or at every
step but the first, and prints, per model, how many each solves and how long its episodes are.

A second table says how far a draw lands from the mode: along each model's mode episodes
(latent and action modes) the world model's posterior is filtered again as in training, and at
every step ``DRAWS`` latents are drawn in place of the mode; it gives the posterior's entropy
(summed over the ``stoch`` categorical variables; a uniform one has ``stoch * ln(classes)``), the
mean probability of each variable's most likely class, the expected number of variables a draw
sets off that class, and how often the actor's mode action on a drawn latent pushes the other way
than on the mode (sign of ``a``), at the first step and over all steps.

    python experiments/mountain_car/latent_draw.py [--resets N] MODEL.zip [MODEL.zip ...]

The notes page: ``docs/notes/plateau.md``.
"""

from __future__ import annotations

import argparse
import math

import gymnasium as gym
import numpy as np
import torch as th

import sb3_raif  # noqa: F401  (env ids)
from sb3_raif import RAIF
from sb3_raif.common.distributions import OneHotDist
from sb3_raif.diagnostics.figures import episode_tensors, record_episode

ENV_ID = "sb3_raif/PixelMountainCar-v0"
#: (posterior latent, action): True draws a sample at every step, False takes the mode, "first"
#: draws the latent at the episode's first step only, "after" at every step but the first
COMBINATIONS = ((False, False), (False, True), (True, False), (True, True), ("first", True), ("after", True))
NAMES = {False: "mode", True: "sampled", "first": "sampled at step 0 only", "after": "sampled after step 0"}
DRAWS = 16


def fix_draws(model: RAIF, sample_latent: bool | str, sample_action: bool) -> None:
    """Make ``predict`` draw the latent and the action as given, whatever ``deterministic`` says."""
    rssm, actor = model.policy.world_model.rssm, model.policy.behavior.actor
    step, act = type(rssm).posterior_step, type(actor).act

    def posterior_step(state, action, embed, is_first=None, sample=True):
        # One env: ``is_first`` is only passed (not None) on the episode's first step.
        draw = {"first": is_first is not None, "after": is_first is None}.get(sample_latent, sample_latent)
        return step(rssm, state, action, embed, is_first, bool(draw))

    rssm.posterior_step = posterior_step
    actor.act = lambda feat, deterministic=False: act(actor, feat, not sample_action)


def play(model: RAIF, seeds: range) -> tuple[int, float]:
    episodes = [record_episode(model, gym.make(ENV_ID), seed=s) for s in seeds]
    return sum(e.success for e in episodes), float(np.mean([len(e.actions) for e in episodes]))


def spread(model: RAIF, seed: int) -> dict[str, np.ndarray]:
    """Along one mode episode, per step: the posterior's entropy, its mean largest class
    probability, the expected number of latent variables a draw sets off their mode, and the share
    of ``DRAWS`` drawn latents on which the actor's mode pushes the other way than on the
    posterior's mode."""
    episode = record_episode(model, gym.make(ENV_ID), deterministic=True, seed=seed)
    policy = model.policy
    rssm, actor = policy.world_model.rssm, policy.behavior.actor
    obs, action, is_first = episode_tensors(model, episode)
    with th.no_grad():
        embed = policy.world_model.encode_obs(obs)[None]
        post, _ = rssm.observe(embed, action[None], is_first[None], sample=False)
        dist = OneHotDist(post["logits"][0], rssm.unimix)
        largest = dist.probs.max(-1).values
        deter = post["deter"][0]
        mode_push = actor(rssm.get_feat({"deter": deter, "stoch": post["stoch"][0]})).mode()[:, 0] > 0
        flips = []
        for _ in range(DRAWS):
            drawn = {"deter": deter, "stoch": dist.sample()}
            flips.append((actor(rssm.get_feat(drawn)).mode()[:, 0] > 0) != mode_push)
    return {
        "entropy": dist.entropy().numpy(),
        "largest": largest.mean(-1).numpy(),
        "off": (1.0 - largest).sum(-1).numpy(),
        "flip": th.stack(flips).float().mean(0).numpy(),
    }


def draws_row(path: str, seeds: range) -> str:
    """Solved resets (mean episode length) under each of :data:`COMBINATIONS`."""
    cells = []
    for sample_latent, sample_action in COMBINATIONS:
        th.manual_seed(0)
        model = RAIF.load(path, device="cpu")
        fix_draws(model, sample_latent, sample_action)
        solved, length = play(model, seeds)
        cells.append(f"{solved} ({length:.0f})")
    return f"| {path} | " + " | ".join(cells) + " |"


def spread_row(path: str, seeds: range) -> str:
    """:func:`spread` over the resets: first steps and all steps averaged."""
    th.manual_seed(0)
    model = RAIF.load(path, device="cpu")
    runs = [spread(model, s) for s in seeds]
    first = {k: float(np.mean([r[k][0] for r in runs])) for k in runs[0]}
    every = {k: float(np.concatenate([r[k] for r in runs]).mean()) for k in runs[0]}
    p = model.policy.preset
    return (
        f"| {path} | {every['entropy']:.1f} of {p.stoch * math.log(p.classes):.1f} "
        f"| {every['largest']:.2f} | {first['off']:.1f} / {every['off']:.1f} of {p.stoch} "
        f"| {first['flip']:.2f} / {every['flip']:.3f} |"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("models", nargs="+")
    parser.add_argument("--resets", type=int, default=40)
    args = parser.parse_args(argv)
    seeds = range(20_000, 20_000 + args.resets)
    head = " | ".join(f"latent {NAMES[lat]}, action {NAMES[act]}" for lat, act in COMBINATIONS)
    print(f"Solved of {args.resets} new resets (mean episode length)\n")
    print(f"| model | {head} |")
    print("|---|" + "---|" * len(COMBINATIONS))
    for path in args.models:
        print(draws_row(path, seeds), flush=True)
    print(
        f"\nAlong the mode episodes of the same resets, {DRAWS} latents drawn per step\n\n"
        "| model | posterior entropy (nats) | largest class probability | variables a draw sets "
        "off the mode: first step / all | push flipped: first step / all |\n|---|---|---|---|---|"
    )
    for path in args.models:
        print(spread_row(path, seeds), flush=True)


if __name__ == "__main__":
    main()
