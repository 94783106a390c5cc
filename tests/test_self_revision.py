"""Self-revision (appendix C, Algorithm 1): hand-worked episodes, alpha=0.4, beta=0.3, eps=1e-3.

Every expected array below was worked out by hand from the recursion
``m+[t] = max(0.4 * m+[t+1], d[t])`` (start ``m+[T] = p[T-1] * k``, cut below 1e-3),
``refresh = clip(p * k + m+, 0, 1)``, ``neg[t] = -0.3 ** (T-t)`` in failed episodes (Algorithm 1's
carry starts at -1 on the final observation o_T, which ``label_episode`` stores, so o_{T-1} gets
-0.3), ``rho = [0, clip(refresh[:-1] + neg[1:], -1, 1)]``.
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sb3_raif.raif.self_revision import preference_rates

F, T_ = False, True


def check(is_expert, is_success, rho_expected, refresh_expected, **kwargs):
    rho, refresh = preference_rates(np.array(is_expert, bool), np.array(is_success, bool), **kwargs)
    assert rho.dtype == np.float32 and refresh.dtype == np.float32
    assert rho.shape == refresh.shape == (len(is_expert),)
    np.testing.assert_allclose(refresh, refresh_expected, rtol=0, atol=1e-7)
    np.testing.assert_allclose(rho, rho_expected, rtol=0, atol=1e-7)


def test_success_at_last_step():
    # carry: t4 = 1, t3 = .4, t2 = .16, t1 = .064, t0 = .0256
    check(
        [F] * 5,
        [F, F, F, F, T_],
        rho_expected=[0.0, 0.0256, 0.064, 0.16, 0.4],
        refresh_expected=[0.0256, 0.064, 0.16, 0.4, 1.0],
    )


def test_success_in_the_middle():
    # nothing after the success: t4 = t3 = 0, t2 = 1, t1 = .4, t0 = .16
    check(
        [F] * 5,
        [F, F, T_, F, F],
        rho_expected=[0.0, 0.16, 0.4, 1.0, 0.0],
        refresh_expected=[0.16, 0.4, 1.0, 0.0, 0.0],
    )


def test_several_successes_restart_the_carry():
    # t4 = 1, t3 = .4, t2 = .16, t1 = max(.064, 1) = 1, t0 = .4
    check(
        [F] * 5,
        [F, T_, F, F, T_],
        rho_expected=[0.0, 0.4, 1.0, 0.16, 0.4],
        refresh_expected=[0.4, 1.0, 0.16, 0.4, 1.0],
    )


def test_success_held_until_the_end():
    # Meta-World style: the episode continues after success. t4 = t3 = t2 = 1, t1 = .4, t0 = .16
    check(
        [F] * 5,
        [F, F, T_, T_, T_],
        rho_expected=[0.0, 0.16, 0.4, 1.0, 1.0],
        refresh_expected=[0.16, 0.4, 1.0, 1.0, 1.0],
    )


def test_failure_decays_negatively_from_the_end():
    # neg = [-.3^5, -.3^4, -.3^3, -.3^2, -.3] = [-.00243, -.0081, -.027, -.09, -.3] (o_5 gets -1);
    # rho[0] is neutral
    check(
        [F] * 5,
        [F] * 5,
        rho_expected=[0.0, -0.0081, -0.027, -0.09, -0.3],
        refresh_expected=[0.0] * 5,
    )


def test_long_failure_negative_part_is_not_eps_cut():
    # neg[t] = -.3^(8-t); the eps cut applies to the positive carry only
    check(
        [F] * 8,
        [F] * 8,
        rho_expected=[0.0, -0.0002187, -0.000729, -0.00243, -0.0081, -0.027, -0.09, -0.3],
        refresh_expected=[0.0] * 8,
    )


def test_expert_episode_with_success_counts_fully():
    # p * k = 1 everywhere, so refresh = clip(1 + m+, 0, 1) = 1
    check(
        [T_] * 5,
        [F, F, F, F, T_],
        rho_expected=[0.0, 1.0, 1.0, 1.0, 1.0],
        refresh_expected=[1.0] * 5,
    )


def test_partly_expert_episode_with_success():
    # m+ = [.0256, .064, .16, .4, 1]; p*k = [1, 1, 0, 0, 0]
    check(
        [T_, T_, F, F, F],
        [F, F, F, F, T_],
        rho_expected=[0.0, 1.0, 1.0, 0.16, 0.4],
        refresh_expected=[1.0, 1.0, 0.16, 0.4, 1.0],
    )


def test_last_expert_step_starts_the_carry():
    # m+[T] = p[4] * k = 1: t4 = max(.4, 0) = .4, t3 = .16, t2 = .064, t1 = max(.0256, 1) = 1, t0 = .4
    # refresh[4] = clip(1 + .4) = 1
    check(
        [F, F, F, F, T_],
        [F, T_, F, F, F],
        rho_expected=[0.0, 0.4, 1.0, 0.064, 0.16],
        refresh_expected=[0.4, 1.0, 0.064, 0.16, 1.0],
    )


def test_expert_episode_with_failure_gets_negative_rates():
    # Algorithm 1 replaces p by p * k = 0 first, so its "(1 - p)" expert mask is a no-op here.
    check(
        [T_] * 5,
        [F] * 5,
        rho_expected=[0.0, -0.0081, -0.027, -0.09, -0.3],
        refresh_expected=[0.0] * 5,
    )
    check(
        [T_, F, T_, F, T_],
        [F] * 5,
        rho_expected=[0.0, -0.0081, -0.027, -0.09, -0.3],
        refresh_expected=[0.0] * 5,
    )


def test_eps_cuts_the_tail():
    # t9..t0: 1, .4, .16, .064, .0256, .01024, .004096, .0016384, .00065536 -> 0, then 0
    check(
        [F] * 10,
        [F] * 9 + [T_],
        rho_expected=[0.0, 0.0, 0.0, 0.0016384, 0.004096, 0.01024, 0.0256, 0.064, 0.16, 0.4],
        refresh_expected=[0.0, 0.0, 0.0016384, 0.004096, 0.01024, 0.0256, 0.064, 0.16, 0.4, 1.0],
    )
    # without the cut the tail goes on: t1 = .00065536, t0 = .000262144
    check(
        [F] * 10,
        [F] * 9 + [T_],
        rho_expected=[0.0, 0.000262144, 0.00065536, 0.0016384, 0.004096, 0.01024, 0.0256, 0.064, 0.16, 0.4],
        refresh_expected=[
            0.000262144,
            0.00065536,
            0.0016384,
            0.004096,
            0.01024,
            0.0256,
            0.064,
            0.16,
            0.4,
            1.0,
        ],
        eps=0.0,
    )


def test_custom_alpha_beta():
    check([F] * 3, [F, F, T_], rho_expected=[0.0, 0.25, 0.5], refresh_expected=[0.25, 0.5, 1.0], alpha=0.5)
    check([F] * 3, [F, F, F], rho_expected=[0.0, -0.25, -0.5], refresh_expected=[0.0] * 3, beta=0.5)


def test_empty_episode():
    rho, refresh = preference_rates(np.zeros(0, bool), np.zeros(0, bool))
    assert rho.shape == refresh.shape == (0,)
    assert rho.dtype == refresh.dtype == np.float32


@pytest.mark.parametrize(
    ("expert", "success", "rho", "refresh"),
    [
        ([F], [T_], [0.0], [1.0]),
        ([F], [F], [0.0], [0.0]),  # neg[0] = -0.3, but the first state is neutral
        ([T_], [F], [0.0], [0.0]),
        ([T_], [T_], [0.0], [1.0]),
    ],
)
def test_length_one(expert, success, rho, refresh):
    check(expert, success, rho, refresh)


def test_accepts_lists_and_zero_one_ints():
    rho, refresh = preference_rates([0, 0, 1], [0, 0, 1])
    np.testing.assert_allclose(refresh, [0.16, 0.4, 1.0], atol=1e-7)
    np.testing.assert_allclose(rho, [0.0, 0.16, 0.4], atol=1e-7)


@pytest.mark.parametrize(
    ("expert", "success", "match"),
    [
        (np.zeros((2, 3), bool), np.zeros((2, 3), bool), "1-D"),
        (np.zeros(3, bool), np.zeros(4, bool), "equal lengths"),
        (np.zeros(3), np.array([0.0, 0.5, 1.0]), "boolean"),
        (np.bool_(True), np.bool_(True), "1-D"),
    ],
)
def test_invalid_inputs(expert, success, match):
    with pytest.raises(ValueError, match=match):
        preference_rates(expert, success)


def test_invalid_hyperparameters():
    with pytest.raises(ValueError):
        preference_rates([0], [1], alpha=1.5)
    with pytest.raises(ValueError):
        preference_rates([0], [1], beta=-0.1)
    with pytest.raises(ValueError):
        preference_rates([0], [1], eps=-1.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=40))
def test_invariants(steps):
    expert = np.array([s[0] for s in steps])
    success = np.array([s[1] for s in steps])
    rho, refresh = preference_rates(expert, success)
    assert rho[0] == 0.0
    assert np.all((refresh >= 0) & (refresh <= 1)) and np.all((rho >= -1) & (rho <= 1))
    # a success step always gets the full weight on its action and on the state it reached
    assert np.all(refresh[success] == 1.0)
    if success.any():
        np.testing.assert_array_equal(rho[1:], refresh[:-1])
        assert np.all(refresh[expert] == 1.0)
    else:
        assert np.all(refresh == 0.0)
        # o_{T-1} gets -beta (o_T's -1 is written by label_episode)
        assert np.all(rho[1:] < 0) and (len(steps) == 1 or np.isclose(rho[-1], -0.3))


def test_module_does_not_import_torch():
    import ast
    import inspect

    import sb3_raif.raif.self_revision as module

    tree = ast.parse(inspect.getsource(module))
    imported = {
        alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.Import)
        for alias in node.names
    }
    imported |= {
        node.module.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, ast.ImportFrom) and node.module
    }
    assert "torch" not in imported and imported <= {"__future__", "numpy", "typing"}
