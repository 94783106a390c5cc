"""Property tests of the sequence buffer across save/load (pickle, as save_replay_buffer writes it).

Random orders of env steps (1-3 envs, episodes of random lengths ending by termination or
truncation), samples and save/load round trips with or without closing the running episodes:
a sampled window never crosses an episode start without ``is_first``, never returns overwritten
(stale) rows, and the buffer never holds more than its capacity.
"""

import pickle
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_buffers import Driver, make_buffer, make_vec, obs_k


@st.composite
def programs(draw: st.DrawFn) -> dict[str, Any]:
    n_envs = draw(st.integers(1, 3))
    ops = st.one_of(
        st.tuples(st.just("step"), st.integers(1, 15)),
        st.tuples(st.just("sample"), st.integers(1, 12)),
        st.tuples(st.just("reload"), st.booleans()),
    )
    return {
        "n_envs": n_envs,
        "capacity": draw(st.integers(4, 40)),
        "ep_lengths": [draw(st.lists(st.integers(1, 14), min_size=1, max_size=4)) for _ in range(n_envs)],
        "terminated": [draw(st.lists(st.booleans(), min_size=1, max_size=3)) for _ in range(n_envs)],
        "ops": draw(st.lists(ops, min_size=1, max_size=25)),
    }


def check_window_invariants(samples: Any, n_envs: int) -> None:
    k = obs_k(samples.obs)  # the env's global step counter of each observation
    episode = samples.obs[..., 1].numpy()
    env_id = samples.obs[..., 0].numpy()
    is_first = samples.is_first.numpy().astype(bool)
    assert (env_id == env_id[:, :1]).all(), "a window stays in one env"
    assert is_first[:, 0].all()
    step = np.diff(k, axis=1)
    inner = ~is_first[:, 1:]
    # Inside an episode rows follow each other; a new start repeats (a closed running episode
    # restarts from the observation it stopped at) or follows its predecessor: never stale rows.
    assert (step[inner] == 1).all()
    assert np.isin(step[~inner], (0, 1)).all()
    crossed = np.diff(episode, axis=1) != 0
    assert not (crossed & inner).any(), "an episode change inside a window is marked is_first"


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(program=programs())
def test_windows_stay_valid_across_save_and_load(program: dict[str, Any]) -> None:
    venv = make_vec(program["ep_lengths"], program["terminated"])
    cap = program["capacity"]
    buffer = make_buffer(venv, cap)
    driver = Driver(venv, buffer)
    for op, arg in program["ops"]:
        if op == "step":
            driver.step(arg)
        elif op == "reload":
            buffer = pickle.loads(pickle.dumps(buffer, protocol=pickle.HIGHEST_PROTOCOL))
            if arg:
                buffer.truncate_last_trajectory()  # load_replay_buffer(truncate_last_traj=True)
            driver.buffer = buffer
        else:
            seq_len = min(arg, cap)
            if buffer.n_valid_windows(seq_len):
                check_window_invariants(buffer.sample(16, seq_len), program["n_envs"])
        assert (buffer.size_per_env() <= cap).all()
        assert buffer.size() <= cap * program["n_envs"]
