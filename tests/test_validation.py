"""Bad input at construction: each a ValueError that says what is accepted."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import sb3_raif  # noqa: F401
from sb3_raif import RAIF, Dreamer

ENV_ID = "sb3_raif/PixelMountainCar-v0"
SMALL = dict(preset="debug", learning_starts=64, buffer_size=1000)


class SpaceEnv(gym.Env):
    """An env with the given spaces (never stepped beyond a few random steps)."""

    def __init__(self, observation_space, action_space=None, length=20):
        self.observation_space = observation_space
        self.action_space = action_space or spaces.Box(-1, 1, (2,), np.float32)
        self.length, self.t = length, 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self.t += 1
        return self.observation_space.sample(), 0.0, False, self.t >= self.length, {"is_success": False}


IMAGE = spaces.Box(0, 255, (16, 16, 3), np.uint8)


@pytest.mark.parametrize(
    "space, match",
    [
        (spaces.Discrete(4), "Discrete"),
        (spaces.Tuple((IMAGE, IMAGE)), "Tuple"),
        (spaces.Box(0, 1, (4, 5), np.float32), r"\(4, 5\)"),
        (spaces.Dict({"cam": IMAGE, "grid": spaces.Box(0, 1, (3, 3), np.float32)}), "grid"),
    ],
)
def test_unsupported_observation_spaces_are_refused(space, match):
    with pytest.raises(ValueError, match=match):
        RAIF("MultiCamPolicy", SpaceEnv(space), **SMALL)


def test_discrete_actions_are_refused():
    with pytest.raises(ValueError, match="continuous Box action space"):
        RAIF("MultiCamPolicy", SpaceEnv(IMAGE, spaces.Discrete(3)), **SMALL)


def test_cameras_and_proprioception_in_one_dict_train_and_act():
    space = spaces.Dict({"cam0": IMAGE, "cam1": IMAGE, "joints": spaces.Box(-1, 1, (7,), np.float32)})
    env = SpaceEnv(space)
    model = RAIF("MultiCamPolicy", env, **{**SMALL, "learning_starts": 16, "train_ratio": 16}, seed=0)
    model.learn(40)
    assert model._n_updates_done > 0
    obs, _ = env.reset()
    action, state = model.predict(obs)
    assert action.shape == (2,) and state.deter.shape[0] == 1


def test_unknown_preset_lists_the_valid_ones():
    with pytest.raises(ValueError, match=r"Unknown preset 'huge'.*tiny"):
        RAIF("MultiCamPolicy", ENV_ID, **{**SMALL, "preset": "huge"})


@pytest.mark.parametrize("key", ["model_lr", "train_ratio", "deterr"])
def test_unknown_or_dead_policy_kwargs_are_errors(key):
    with pytest.raises(
        ValueError, match=rf"unknown policy_kwargs \['{key}'\]; the policy's arguments.*acting_latent"
    ):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, policy_kwargs={key: 1})


def test_preset_kwargs_set_the_preset_fields():
    model = RAIF(
        "MultiCamPolicy", ENV_ID, **SMALL, preset_kwargs=dict(deter=48, kl_dyn=0.4), imagination_horizon=2
    )
    preset = model.policy.preset
    assert (preset.deter, preset.kl_dyn, preset.imagination_horizon) == (48, 0.4, 2)
    assert model.policy.world_model.rssm.deter_size == 48 and model.imagination_horizon == 2
    assert "deter" not in model.policy_kwargs, "policy_kwargs hold the policy's own arguments"


@pytest.mark.parametrize(
    "preset_kwargs, error, match",
    [
        (dict(deterr=48), ValueError, r"unknown preset_kwargs \['deterr'\].*sizes: deter, stoch"),
        (dict(acting_latent="mode"), ValueError, r"not preset fields \(policy arguments go in policy_kwargs"),
        (dict(deter="big"), ValueError, r"Preset\.deter must be an int, got 'big' \(str\)"),
        (dict(kl_dyn="0.5"), ValueError, r"Preset\.kl_dyn must be a number, got '0\.5'"),
        (
            "dict(deter=48)",
            TypeError,
            r"must be a dict of preset fields, got str.*preset_kwargs: \{deter: 256\}",
        ),
    ],
)
def test_bad_preset_kwargs_say_what_was_expected(preset_kwargs, error, match):
    with pytest.raises(error, match=match):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, preset_kwargs=preset_kwargs)


@pytest.mark.parametrize("key", ["gamma", "batch_size", "actor_lr", "gae_lambda"])
def test_constructor_values_cannot_also_come_from_preset_kwargs(key):
    with pytest.raises(ValueError, match=rf"\['{key}'\] are RAIF arguments.*RAIF\({key}=\.\.\.\)"):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, preset_kwargs={key: 1})


def test_preset_fields_in_policy_kwargs_still_work_with_a_warning():
    # the way before preset_kwargs: the same preset, and the user's dict is left as it was
    given = dict(deter=48, acting_latent="mode")
    with pytest.warns(FutureWarning, match=r"pass RAIF\(preset_kwargs=dict\(deter=48\)\) instead") as caught:
        old_way = RAIF("MultiCamPolicy", ENV_ID, **SMALL, policy_kwargs=given)
    assert caught[0].filename == __file__, "the warning points at the user's line"
    with pytest.warns(FutureWarning, match=r"pass Dreamer\(preset_kwargs=") as caught:
        Dreamer("MultiCamPolicy", ENV_ID, **SMALL, policy_kwargs=dict(deter=48))
    assert caught[0].filename == __file__
    new_way = RAIF(
        "MultiCamPolicy",
        ENV_ID,
        **SMALL,
        preset_kwargs=dict(deter=48),
        policy_kwargs=dict(acting_latent="mode"),
    )
    assert old_way.policy.preset == new_way.policy.preset and old_way.preset_kwargs == {"deter": 48}
    assert given == dict(deter=48, acting_latent="mode") and old_way.policy.acting_latent == "mode"
    with pytest.raises(ValueError, match=r"\['deter'\] given in both preset_kwargs and policy_kwargs"):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, preset_kwargs=dict(deter=48), policy_kwargs=dict(deter=48))
    with pytest.warns(FutureWarning), pytest.raises(ValueError, match=r"RAIF\(gamma=\.\.\.\)"):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, policy_kwargs=dict(gamma=0.9))


def test_preset_kwargs_are_saved_and_loaded(tmp_path):
    model = RAIF("MultiCamPolicy", ENV_ID, **SMALL, preset_kwargs=dict(deter=48))
    model.save(tmp_path / "model.zip")
    loaded = RAIF.load(tmp_path / "model.zip")
    assert loaded.preset_kwargs == {"deter": 48} and loaded.policy.preset == model.policy.preset


@pytest.mark.parametrize(
    "key, value",
    [("use_crspp", False), ("use_ig", False), ("precision", "float32"), ("compile_networks", True)],
)
def test_policy_kwargs_may_not_contradict_what_raif_passes_its_policy(key, value):
    # RAIF hands these to the policy from its own arguments; a different value in policy_kwargs
    # would be overridden without a word.
    with pytest.raises(ValueError, match=rf"\['{key}'\] are RAIF arguments.*RAIF\({key}=\.\.\.\)"):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, policy_kwargs={key: value})
    agreeing = RAIF("MultiCamPolicy", ENV_ID, **SMALL, **{key: value}, policy_kwargs={key: value})
    assert getattr(agreeing, key) == value


def test_a_loaded_model_takes_a_new_precision(tmp_path):
    # The saved policy_kwargs hold the arguments the model was built with; load's keyword wins.
    RAIF("MultiCamPolicy", ENV_ID, **SMALL).save(tmp_path / "model.zip")
    loaded = RAIF.load(tmp_path / "model.zip", precision="float32")
    assert loaded.precision == "float32" and loaded.policy_kwargs["precision"] == "float32"


def test_constructor_values_reach_the_preset():
    model = RAIF("MultiCamPolicy", ENV_ID, **SMALL, gamma=0.9, gae_lambda=0.5, batch_size=3)
    config = model.policy.preset
    assert (config.gamma, config.gae_lambda, config.batch_size) == (0.9, 0.5, 3)
    assert model.policy.behavior.gamma == 0.9 and model.policy.behavior.lam == 0.5


def test_a_sequence_longer_than_the_buffer_can_hold_is_refused():
    with pytest.raises(ValueError, match="sequence_length=40 is longer than an env's share"):
        RAIF("MultiCamPolicy", ENV_ID, **{**SMALL, "buffer_size": 30}, sequence_length=40)
    small_positive = dict(replay_buffer_kwargs=dict(positive_buffer_size=30))
    with pytest.raises(ValueError, match="positive buffer M\\+"):
        RAIF("MultiCamPolicy", ENV_ID, **{**SMALL, "buffer_size": 100}, sequence_length=40, **small_positive)


def test_a_sequence_longer_than_an_episode_warns():
    gym.register(
        "sb3_raif_tests/Short-v0", entry_point=lambda: SpaceEnv(IMAGE, length=1000), max_episode_steps=10
    )
    env = gym.make("sb3_raif_tests/Short-v0")
    with pytest.warns(UserWarning, match="longer than an episode can fill"):
        RAIF("MultiCamPolicy", env, **SMALL, sequence_length=20)


def test_command_line_overrides_are_python_literals_and_bad_ones_say_what_was_expected():
    from sb3_raif.hyperparams import key_values

    assert key_values(["batch_size=8", "acting_latent='mode'", "decoder=None"]) == {
        "batch_size": 8,
        "acting_latent": "mode",
        "decoder": None,
    }
    with pytest.raises(ValueError, match=r"--policy-kwargs: expected KEY=VALUE, got 'stride'"):
        key_values(["stride"], "--policy-kwargs")
    with pytest.raises(ValueError, match="expected KEY=VALUE"):
        key_values(["2x=1"])
    with pytest.raises(ValueError, match=r"acting_latent='mode' is not a Python literal \(quote a string"):
        key_values(["acting_latent=mode"])


def test_flat_settings_split_into_arguments_preset_kwargs_and_policy_kwargs():
    from sb3_raif import DAIVPG
    from sb3_raif.hyperparams import split_arguments

    values = dict(batch_size=8, kl_dyn=0.4, acting_latent="mode", efe_precision=2.0)
    assert split_arguments(values) == dict(
        batch_size=8,
        preset_kwargs={"kl_dyn": 0.4},
        policy_kwargs={"acting_latent": "mode", "efe_precision": 2.0},
    )
    # a subclass's own arguments and RAIF's, which it takes by keyword
    assert split_arguments(values, DAIVPG) == dict(
        batch_size=8,
        efe_precision=2.0,
        preset_kwargs={"kl_dyn": 0.4},
        policy_kwargs={"acting_latent": "mode"},
    )


def test_policy_names_are_listed_and_a_dict_space_is_sent_to_multicampolicy():
    with pytest.raises(
        ValueError, match=r"'MultiInputPolicy' unknown to RAIF: expected one of \['CnnPolicy'"
    ):
        RAIF("MultiInputPolicy", ENV_ID, **SMALL)
    cameras = spaces.Dict({"cam0": IMAGE, "cam1": IMAGE})
    with pytest.raises(ValueError, match=r"for a Dict observation space .* RAIF\('MultiCamPolicy'"):
        RAIF("MlpPolicy", SpaceEnv(cameras), **SMALL)


def test_an_action_box_of_more_than_one_dimension_is_refused():
    with pytest.raises(ValueError, match=r"1-D Box action space, got shape \(2, 2\)"):
        RAIF("MultiCamPolicy", SpaceEnv(IMAGE, spaces.Box(-1, 1, (2, 2), np.float32)), **SMALL)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(success_discount=5.0), ValueError, r"success_discount must lie in \[0, 1\]"),
        (dict(failure_decay=-3), ValueError, r"failure_decay must lie in \[0, 1\]"),
        (dict(expert_data=5), TypeError, "expert_data must be a Minari dataset id or a path"),
    ],
)
def test_self_revision_rates_and_the_seed_data_are_checked_at_construction(kwargs, error, match):
    with pytest.raises(error, match=match):
        RAIF("MultiCamPolicy", ENV_ID, **SMALL, **kwargs)


def test_predict_checks_episode_start_against_the_batch():
    model = RAIF("MultiCamPolicy", ENV_ID, **SMALL)
    obs = np.stack([model.env.observation_space.sample() for _ in range(2)])
    _, state = model.predict(obs, episode_start=True)  # one flag for every observation
    model.predict(obs, state=state, episode_start=np.array([False, True]))
    with pytest.raises(ValueError, match=r"one flag per observation, shape \(2,\), got shape \(1,\)"):
        model.predict(obs, state=state, episode_start=[True])


def test_a_replay_buffer_of_another_env_or_a_missing_file_is_refused(tmp_path):
    pixels = RAIF("MultiCamPolicy", ENV_ID, **SMALL)
    other = RAIF("MultiCamPolicy", SpaceEnv(IMAGE), **SMALL)
    other.save_replay_buffer(tmp_path / "other")
    with pytest.raises(ValueError, match=r"holds observations Box\(0, 255, \(3, 16, 16\).*this model has"):
        pixels.load_replay_buffer(tmp_path / "other")
    with pytest.raises(
        FileNotFoundError, match=r"no replay buffer file at .*nope\.pkl \(nor .*nope\.pkl\.pkl\)"
    ):
        pixels.load_replay_buffer(tmp_path / "nope.pkl")


def test_a_file_of_another_algorithm_names_it(tmp_path):
    from stable_baselines3 import SAC

    Dreamer("MultiCamPolicy", ENV_ID, **SMALL).save(tmp_path / "dreamer")
    with pytest.raises(
        ValueError, match=r"saved by Dreamer: load it with Dreamer\.load\(\), not RAIF\.load\(\)"
    ):
        RAIF.load(tmp_path / "dreamer")
    assert Dreamer.load(tmp_path / "dreamer").saved_by == "Dreamer"
    SAC("MlpPolicy", "Pendulum-v1", buffer_size=100).save(tmp_path / "sac")
    with pytest.raises(
        ValueError, match=r"saved by another algorithm \(its policy comes from stable_baselines3"
    ):
        RAIF.load(tmp_path / "sac")
