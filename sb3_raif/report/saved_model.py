"""What the model commands share: a saved RAIF loaded on a fresh env, and their errors as messages."""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Any

__all__ = ["make_env", "on_saved_model"]


def make_env(env_id: str):
    """``gym.make(env_id)``, or None after printing why it cannot be made."""
    import gymnasium as gym

    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        print(f"error: cannot make env {env_id!r}: {error}", file=sys.stderr)
        return None


def on_saved_model(
    model_path: str, env_id: str, device: str, work: Callable[[Any, Any], Any]
) -> tuple[bool, Any]:
    """``work(model, env)`` on the RAIF saved at ``model_path``, loaded on a new ``env_id`` env.

    :return: ``(True, what work returned)``, or ``(False, None)`` after printing why the env, the
        model or the work failed (a missing file, a wrong space, a bad argument); the env is closed
        either way
    """
    import sb3_raif

    env = make_env(env_id)
    if env is None:
        return False, None
    try:
        return True, work(sb3_raif.RAIF.load(model_path, env=env, device=device), env)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return False, None
    finally:
        env.close()
