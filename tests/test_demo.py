"""make demo trains the agent of raif.yml's mountain-car block (the one the protocol measures)."""

import yaml

from sb3_raif import demo, hyperparams


def test_demo_settings_are_raif_yml_s_mountain_car_block():
    block = hyperparams.hyperparams_block(hyperparams.hyperparams_file("raif"), demo.PIXEL_ID)
    arguments, _ = demo.demo_settings()
    assert arguments == {key: block[key] for key in demo.ZOO_ARGUMENTS if key in block}
    assert arguments["preset"] == "tiny" and arguments["train_ratio"] == 64


def test_demo_settings_follow_the_file(tmp_path, monkeypatch):
    conf = tmp_path / "raif.yml"
    block = {
        "preset": "debug",
        "batch_size": 3,
        "preset_kwargs": {"kl_dyn": 0.4},
        "n_timesteps": 5,
        "policy_kwargs": "dict(acting_latent='mode')",
    }
    conf.write_text(yaml.safe_dump({demo.PIXEL_ID: block}))
    monkeypatch.setattr(hyperparams, "hyperparams_file", lambda algo: conf)
    arguments, policy_kwargs = demo.demo_settings()
    # n_timesteps is the zoo's, not RAIF's
    assert arguments == {"preset": "debug", "batch_size": 3, "preset_kwargs": {"kl_dyn": 0.4}}
    assert policy_kwargs == {"acting_latent": "mode"}
