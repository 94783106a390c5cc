"""The compiled scans (``compile_networks``) compute what the eager ones compute.

Inductor draws its own random numbers; with ``torch._inductor.config.fallback_random`` it calls
PyTorch's eager random ops instead, in program order (each step's sample depends on the previous
one, so the order is forced), which makes sampled runs comparable number for number. Tolerance
1e-5: the same float32 arithmetic, fused and reordered by Inductor.
"""

from __future__ import annotations

import shutil

import pytest
import torch as th

from sb3_raif.common.networks import frozen
from sb3_raif.common.presets import get_preset
from sb3_raif.raif.behavior import Behavior
from sb3_raif.raif.preference import CRSPP
from sb3_raif.raif.world_model import FILTER_BLOCK, RSSM, WorldModel

pytestmark = pytest.mark.skipif(
    shutil.which("g++") is None and shutil.which("c++") is None, reason="torch.compile needs a C++ compiler"
)

PRESET = get_preset("debug")
EMBED, ACTION = 24, 2


@pytest.fixture(autouse=True)
def eager_random_numbers():
    import torch._dynamo
    import torch._inductor.config

    torch._dynamo.reset()
    with torch._inductor.config.patch(fallback_random=True):
        yield
    torch._dynamo.reset()


def _grads(loss: th.Tensor, tensors: list[th.Tensor]) -> list[th.Tensor]:
    return list(th.autograd.grad(loss, tensors, allow_unused=True))


def _start_states(n: int) -> dict[str, th.Tensor]:
    """``n`` flattened start states with one-hot ``stoch``, as imagination receives them."""
    index = th.randint(PRESET.classes, (n, PRESET.stoch))
    return {
        "deter": th.randn(n, PRESET.deter),
        "stoch": th.nn.functional.one_hot(index, PRESET.classes).float(),
        "logits": th.randn(n, PRESET.stoch, PRESET.classes),
    }


def _imagination_setup() -> tuple[WorldModel, Behavior, dict[str, th.Tensor]]:
    th.manual_seed(0)
    world_model = WorldModel({"image": (3, 16, 16)}, ACTION, PRESET)
    return world_model, Behavior(PRESET, world_model.feat_dim, ACTION), _start_states(6)


def _observe_run(model, embed, action, is_first, compiled: bool):
    th.manual_seed(3)
    if isinstance(model, RSSM):
        post, prior = model.observe(embed, action, is_first, compiled=compiled)
    else:
        post, prior = model.observe(embed, is_first, compiled=compiled)
    # every output enters the loss, the one-hot samples through their straight-through gradient
    loss = (
        post["deter"].square().sum()
        + (post["logits"] * prior["logits"]).sum() * 1e-2
        + (post["stoch"] * post["logits"]).sum()
        + (prior["stoch"] * prior["logits"]).sum()
    )
    params = [p for p in model.parameters() if p.requires_grad]
    return post, prior, _grads(loss, [embed, *params])


# The heavier compiled graphs compile their C++ for 40-85 s each from a cold Inductor cache on a
# 2-core AVX2 CPU, so they run with `make test-slow`; the preference rollout keeps the compiled
# path in `make test`.
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["rssm", "crspp"])
def test_compiled_filter_matches_eager(kind):
    th.manual_seed(0)
    model = RSSM(ACTION, EMBED, PRESET) if kind == "rssm" else CRSPP(EMBED, PRESET)
    batch, length = 3, FILTER_BLOCK + 2  # a full block and a ragged one
    embed = th.randn(batch, length, EMBED, requires_grad=True)
    action = th.rand(batch, length, ACTION) * 2 - 1
    is_first = th.zeros(batch, length)
    is_first[:, 0] = 1
    is_first[1, FILTER_BLOCK + 1] = 1  # a reset inside the second block
    eager = _observe_run(model, embed, action, is_first, compiled=False)
    compiled = _observe_run(model, embed, action, is_first, compiled=True)
    for part in (0, 1):
        for key in ("deter", "stoch", "logits"):
            th.testing.assert_close(compiled[part][key], eager[part][key], atol=1e-5, rtol=1e-5)
    for got, want in zip(compiled[2], eager[2]):
        assert (got is None) == (want is None)
        if want is not None:
            th.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)
    stoch = compiled[0]["stoch"]
    assert th.equal(stoch.sum(-1), th.ones_like(stoch.sum(-1)))  # still one-hot samples


def test_compiled_preference_rollout_matches_eager():
    th.manual_seed(0)
    crspp = CRSPP(EMBED, PRESET)
    n = 5
    start = _start_states(n)
    runs = []
    for compiled in (False, True):
        th.manual_seed(5)
        with th.no_grad():
            runs.append(crspp.imagine(start, 3, compiled=compiled))
    for key in ("deter", "stoch", "logits"):
        th.testing.assert_close(runs[1][key], runs[0][key], atol=1e-5, rtol=1e-5)
    assert runs[1]["stoch"].shape == (4, n, PRESET.stoch, PRESET.classes)


@pytest.mark.slow
def test_compiled_imagination_matches_eager():
    world_model, behavior, start = _imagination_setup()
    runs = []
    for fn in (behavior._imagine, behavior._compiled_fn("_imagine")):
        th.manual_seed(7)
        with frozen(world_model):
            traj = fn(world_model, start, 3)
        loss = (traj["feat"].square().sum() + traj["action"].sum() + traj["policy_entropy"].sum()) * 1e-2
        runs.append((traj, _grads(loss, list(behavior.actor.parameters()))))
    (eager, eager_grads), (compiled, compiled_grads) = runs
    for key in ("deter", "stoch", "logits", "feat", "action", "policy_entropy"):
        th.testing.assert_close(compiled[key], eager[key], atol=1e-5, rtol=1e-5)
    for got, want in zip(compiled_grads, eager_grads):
        th.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)
    assert any(g.abs().sum() > 0 for g in eager_grads)  # the actor is trained through the dynamics


@pytest.mark.slow
def test_raif_trains_with_compiled_networks(tmp_path):
    """End to end: the compiled update (every compiled part on) runs, learns finite losses,
    leaves the weights it compiled as plain state (save keys unchanged), and a model with compiled
    graphs saves, copies and loads (the graphs are not pickled).

    ``slow`` (about 2 minutes of compiling on 2 cores; ``compile_networks`` is off by default): the
    compiled parts' equivalence with the eager ones stays in ``make test`` above."""
    import copy

    import gymnasium as gym
    import numpy as np

    import sb3_raif  # noqa: F401
    from sb3_raif import RAIF

    env = gym.make("sb3_raif/PixelMountainCar-v0")
    model = RAIF(
        "MultiCamPolicy",
        env,
        preset="debug",
        seed=0,
        learning_starts=64,
        train_ratio=32,
        compile_networks=True,
    )
    keys = set(model.policy.state_dict())
    model.learn(96)
    assert model.logger.name_to_value  # losses were logged
    values = {
        k: v for k, v in model.logger.name_to_value.items() if k.startswith(("world_model/", "behavior/"))
    }
    assert values and all(v == v and abs(v) < float("inf") for v in values.values())
    assert set(model.policy.state_dict()) == keys
    assert model.policy.world_model.rssm._compiled and model.policy.crspp._compiled
    assert model.policy.behavior._compiled
    copy.deepcopy(model.policy)  # compiled graphs are dropped, not copied
    obs, _ = env.reset(seed=1)
    model.save(tmp_path / "compiled")
    loaded = RAIF.load(tmp_path / "compiled", env=env)
    assert loaded.compile_networks and loaded.policy.compile_networks
    state = None
    for _ in range(3):
        action, state = model.predict(obs, state=state, deterministic=True)
    state = None
    for _ in range(3):
        loaded_action, state = loaded.predict(obs, state=state, deterministic=True)
    np.testing.assert_allclose(loaded_action, action, atol=1e-6)


@pytest.mark.slow
def test_compiled_behaviour_losses_match_eager():
    """The compiled heads, returns and losses of ``Behavior.losses`` equal the eager ones."""
    import copy

    world_model, behavior, start = _imagination_setup()
    start_cont = th.tensor([1.0, 1.0, 0.0, 1.0, 1.0, 1.0])
    runs = []
    for compiled in (False, True):
        copy_ = copy.deepcopy(behavior)  # same weights and return-normaliser state for both runs
        th.manual_seed(11)
        actor_loss, critic_loss, metrics, _ = copy_.losses(
            world_model, start, start_cont=start_cont, horizon=3, compiled=compiled
        )
        params = list(copy_.actor.parameters()) + list(copy_.critic.trainable_parameters())
        grads = th.autograd.grad(actor_loss + critic_loss, params, allow_unused=True)
        runs.append((actor_loss, critic_loss, metrics, grads, copy_.return_normalizer.high.clone()))
    (a0, c0, m0, g0, h0), (a1, c1, m1, g1, h1) = runs
    th.testing.assert_close(a1, a0, atol=1e-5, rtol=1e-4)
    th.testing.assert_close(c1, c0, atol=1e-5, rtol=1e-4)
    th.testing.assert_close(h1, h0)
    assert m1.keys() == m0.keys()
    for got, want in zip(g1, g0):
        assert (got is None) == (want is None)
        if want is not None:
            th.testing.assert_close(got, want, atol=1e-5, rtol=1e-4)


def test_compiled_acting_matches_eager():
    """``compile_networks`` compiles the acting step: the same actions and states, step by step,
    for two envs through an episode start of one of them (the compiled step always runs the reset,
    masked by the flags; the eager one skips it when no env starts)."""
    import gymnasium as gym
    import numpy as np

    import sb3_raif  # noqa: F401
    from sb3_raif import RAIF

    env = gym.make("sb3_raif/PixelMountainCar-v0")
    model = RAIF("MultiCamPolicy", env, preset="debug", seed=0, learning_starts=64)
    policy = model.policy
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(4, 2, *env.observation_space.shape), dtype=np.uint8)
    starts = [
        np.array([True, True]),
        np.array([False, False]),
        np.array([False, True]),
        np.array([False, False]),
    ]
    runs = []
    for compiled in (False, True):
        policy.compile_networks = compiled
        th.manual_seed(3)
        state, steps = None, []
        for obs, start in zip(frames, starts):
            action, state = policy.predict(obs, state=state, episode_start=start)
            steps.append((action, *state))
        runs.append(steps)
    assert policy._compiled and "_act_step" in policy._compiled
    for eager_step, compiled_step in zip(*runs):
        for want, got in zip(eager_step, compiled_step):
            np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-5)
    assert np.isin(runs[1][-1][2], (0.0, 1.0)).all()  # the compiled step still draws one-hot latents
