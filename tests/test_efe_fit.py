"""``sb3_raif.daivpg.efe_fit``: the window's cost-to-go and the policy's rank by hand, and on a
small trained DAIVPG: the model left as it was, the same numbers twice, the measures moving with G."""

import pytest
import torch as th

import sb3_raif  # noqa: F401
from sb3_raif import DAIVPG, RAIF, HimstAIF
from sb3_raif.daivpg.efe_fit import efe_fit, lower_share, window_returns

ENV_ID = "sb3_raif/PixelMountainCar-v0"
FAST = dict(
    preset="debug", learning_starts=64, train_ratio=32, buffer_size=3_000, batch_size=4, sequence_length=8
)
DATA = "sb3_raif/mountain-car-expert-v0"


def test_window_returns_by_hand():
    cost = th.tensor([[1.0, 2.0, 3.0]])
    bootstrap = th.tensor([[10.0, 20.0, 30.0, 40.0]])
    ones = th.ones(1, 3)
    # transition 1 enters a new episode: transition 0 bootstraps at row 1 instead of going on
    got = window_returns(cost, ones, th.tensor([[1.0, 0.0, 1.0]]), bootstrap, gamma=0.5)
    assert got[0, 0].item() == pytest.approx(1 + 0.5 * 20)
    assert got[0, 2].item() == pytest.approx(3 + 0.5 * 40)
    # a true terminal at row 2: nothing after it counts
    got = window_returns(cost, th.tensor([[1.0, 0.0, 1.0]]), ones, bootstrap, gamma=0.5)
    assert got[0].tolist() == pytest.approx([1 + 0.5 * 2, 2, 3 + 0.5 * 40])
    # one episode throughout: the discounted sum bootstrapped at the last row
    got = window_returns(cost, ones, ones, bootstrap, gamma=0.5)
    assert got[0, 0].item() == pytest.approx(1 + 0.5 * 2 + 0.25 * 3 + 0.125 * 40)


def test_lower_share_by_hand():
    others = th.tensor([[1.0, 5.0], [2.0, 6.0], [3.0, 7.0], [4.0, 8.0]])  # K = 4 values at 2 states
    assert lower_share(others, th.tensor([2.5, 0.0])).tolist() == [0.5, 0.0]


@pytest.fixture(scope="module")
def trained(mountain_car_seed_data):
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(mountain_car_seed_data))
        model = DAIVPG("MultiCamPolicy", ENV_ID, seed=0, expert_data=DATA, **FAST)
        model.learn(160)
    return model


def test_efe_fit_leaves_the_model_as_it_was_and_repeats_itself(trained):
    params = {k: v.clone() for k, v in trained.policy.state_dict().items()}
    rows, updates = trained.replay_buffer.pos, trained._n_updates_done
    th.manual_seed(123)
    expected_draw = th.rand(3)
    th.manual_seed(123)
    first = efe_fit(trained, batches=2)
    assert th.equal(th.rand(3), expected_draw)  # the caller's random state is untouched
    assert all(th.equal(params[k], v) for k, v in trained.policy.state_dict().items())
    assert (trained.replay_buffer.pos, trained._n_updates_done) == (rows, updates)
    assert efe_fit(trained, batches=2) == first
    value, cost, policy = first["value"], first["cost"], first["policy"]
    assert value["transitions"] > 0 and value["rmse"] >= 0.0 and value["td_rmse"] >= 0.0
    # mountain car pays -1 per simulator step until the flag: the step cost is at least the reward's
    assert cost["reward_mean"] < 0 and cost["epistemic_mean"] >= 0
    assert cost["mean"] == pytest.approx(-cost["reward_mean"] - cost["epistemic_mean"], rel=1e-6)
    assert 0.0 <= policy["lower_share"] <= 1.0 and policy["actor_std"] > 0


def test_the_policy_measures_follow_G(trained, monkeypatch):
    """With G = |a|^2 the untrained actor's mode (near 0) is among the lowest actions; with -|a|^2
    among the highest; a G flat in the action has no spread over actions."""
    behavior, world_model = trained.policy.behavior, trained.policy.world_model
    with th.no_grad():
        _, post, _ = world_model.loss(trained.replay_buffer.sample(4, 8))
        mode = behavior.actor(world_model.get_feat(post)).mode()
    assert mode.abs().max() < 0.5  # what the two checks below rely on
    monkeypatch.setattr(behavior, "efe", lambda feat, action, slow=False: action.square().sum(-1))
    bowl = efe_fit(trained, batches=1)["policy"]
    monkeypatch.setattr(behavior, "efe", lambda feat, action, slow=False: -action.square().sum(-1))
    cap = efe_fit(trained, batches=1)["policy"]
    assert bowl["lower_share"] < 0.3 < 0.7 < cap["lower_share"]
    assert bowl["mode_minus_uniform"] < 0 < cap["mode_minus_uniform"]
    monkeypatch.setattr(behavior, "efe", lambda feat, action, slow=False: feat[..., 0] + 0 * action[..., 0])
    flat = efe_fit(trained, batches=1)
    assert flat["action"]["over_actions_std"] == pytest.approx(0.0, abs=1e-6)
    assert flat["action"]["ratio"] == pytest.approx(0.0, abs=1e-4)
    assert flat["policy"]["lower_share"] == 0.0


def test_efe_fit_refuses_what_it_cannot_read():
    model = RAIF("MultiCamPolicy", ENV_ID, seed=0, **FAST)
    with pytest.raises(TypeError, match=r"needs a DAIVPG or HimstAIF .* got RAIF"):
        efe_fit(model)
    empty = HimstAIF("MultiCamPolicy", ENV_ID, seed=0, **FAST)
    with pytest.raises(ValueError, match="needs a replay buffer with windows of 8 steps"):
        efe_fit(empty)
    with pytest.raises(ValueError, match="batches must be >= 1 and actions >= 2"):
        efe_fit(empty, actions=1)


def test_report_objective_reads_a_saved_efe_baseline(trained, tmp_path, capsys):
    from sb3_raif.report import main as report_main

    trained.save(tmp_path / "agent.zip")
    trained.save_replay_buffer(tmp_path / "buffer.pkl")
    args = ["objective", str(tmp_path / "agent.zip"), ENV_ID, "--buffer", str(tmp_path / "buffer.pkl")]
    assert report_main([*args, "--batches", "2"]) == 0
    out = capsys.readouterr().out
    for row in ("| G |", "| the window's discounted cost-to-go |", "| the one-step TD target |"):
        assert row in out
    assert "replayed transitions (2 batches of 4 x 8)" in out and "uniform actions has a lower G" in out
    assert "term of G" not in out  # RAIF's imagined-rollout table is not for a policy without imagination
    assert report_main(["objective", str(tmp_path / "none.zip"), ENV_ID, "--buffer", "x"]) == 2
    assert "no model file at" in capsys.readouterr().err
