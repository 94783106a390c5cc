"""What the model commands share: making the env a saved model plays."""

from __future__ import annotations

import sys


def _make_env(env_id: str):
    """``gym.make(env_id)``, or None after printing why it cannot be made."""
    import gymnasium as gym

    try:
        return gym.make(env_id)
    except gym.error.Error as error:
        print(f"error: cannot make env {env_id!r}: {error}", file=sys.stderr)
        return None
