"""What the model commands share: a saved agent of this package loaded on a fresh env, and their
errors as messages."""

from __future__ import annotations

import json
import sys
import zipfile
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sb3_raif.raif.raif import RAIF

__all__ = ["algorithm_of", "make_env", "on_saved_model"]


def algorithm_of(model_path: str) -> type[RAIF]:
    """The algorithm of this package that saved the model at ``model_path`` (the file's
    ``saved_by``: RAIF, Dreamer, DAIVPG or HimstAIF; RAIF for a file saved before it was recorded).

    :raises FileNotFoundError: no file there
    :raises ValueError: the file is not a complete model zip
    """
    import sb3_raif
    from sb3_raif.common.atomic import check_model_zip
    from sb3_raif.raif.raif import PACKAGE_ALGORITHMS

    with zipfile.ZipFile(check_model_zip(model_path)) as archive:
        saved_by = json.loads(archive.read("data")).get("saved_by")
    return getattr(sb3_raif, saved_by) if saved_by in PACKAGE_ALGORITHMS else sb3_raif.RAIF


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
    """``work(model, env)`` on the agent saved at ``model_path`` (by the algorithm that saved it,
    :func:`algorithm_of`), loaded on a new ``env_id`` env.

    :return: ``(True, what work returned)``, or ``(False, None)`` after printing why the env, the
        model or the work failed (a missing file, a wrong space, a bad argument); the env is closed
        either way
    """
    env = make_env(env_id)
    if env is None:
        return False, None
    try:
        return True, work(algorithm_of(model_path).load(model_path, env=env, device=device), env)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"error: {error}", file=sys.stderr)
        return False, None
    finally:
        env.close()
