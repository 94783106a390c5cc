"""Where this package's rl-zoo3 hyperparameter files are, and how to read one block of them.

The files (``sb3_raif/zoo/hyperparams/<algo>.yml``, installed with the package) serve the rl-zoo3
runs (:mod:`sb3_raif.zoo`), the benchmark and the experts' training (:mod:`sb3_raif.experts`); this
module sits below all three, so none of them imports another for it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path
from typing import Any

__all__ = ["HYPERPARAMS_DIR", "hyperparams_block", "hyperparams_file", "key_values", "split_arguments"]

#: The folder of the hyperparameter files that come with the package.
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "zoo" / "hyperparams"


def hyperparams_file(algo: str) -> Path:
    """``<algo>.yml`` of this package, else ``./zoo_hyperparams/<algo>.yml`` (a file of your own).

    :raises FileNotFoundError: neither exists (the message lists the algorithms that have one)
    """
    candidates = [HYPERPARAMS_DIR / f"{algo}.yml", Path.cwd() / "zoo_hyperparams" / f"{algo}.yml"]
    for path in candidates:
        if path.exists():
            return path
    known = sorted(p.stem for p in HYPERPARAMS_DIR.glob("*.yml"))
    raise FileNotFoundError(
        f"no hyperparameter file for {algo!r}: looked at {', '.join(map(str, candidates))}; this package "
        f"has {', '.join(known)} (a file of your own goes in ./zoo_hyperparams/{algo}.yml, rl-zoo3's format)"
    )


def hyperparams_blocks(conf_file: str | Path) -> dict:
    """Every block of an rl-zoo3 hyperparameter file, by env id (``default`` among them if it has one)."""
    import yaml

    with open(conf_file) as handle:
        return yaml.load(handle, Loader=yaml.UnsafeLoader) or {}


def hyperparams_block(conf_file: str | Path, env_id: str) -> dict:
    """The block of ``env_id`` in an rl-zoo3 hyperparameter file (else its ``default`` block, or {})."""
    blocks = hyperparams_blocks(conf_file)
    return dict(blocks.get(env_id, blocks.get("default", {})) or {})


def key_values(pairs: Iterable[str], what: str = "arguments") -> dict[str, Any]:
    """``["batch_size=8", "acting_latent='mode'"]`` to ``{"batch_size": 8, "acting_latent": "mode"}``:
    command-line overrides, each value a Python literal (as the yml files' values are).

    :param what: names the overrides in an error (e.g. ``"--policy-kwargs"``)
    :raises ValueError: a pair without ``=``, a key that is not a Python name, or a value that is
        not a literal (a string needs its quotes: ``name='mode'``)
    """
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.isidentifier():
            raise ValueError(f"{what}: expected KEY=VALUE, got {pair!r}")
        try:
            out[key] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise ValueError(
                f"{what}: {key}={value!r} is not a Python literal (quote a string: {key}='...')"
            ) from None
    return out


def split_arguments(values: dict[str, Any], algo: type | None = None) -> dict[str, Any]:
    """Flat ``KEY=VALUE`` settings (a benchmark's command line) as the keyword arguments of ``algo``
    (default :class:`~sb3_raif.RAIF`): its own arguments as they are, the preset's fields in
    ``preset_kwargs``, the rest in ``policy_kwargs`` (the policy checks them)."""
    import inspect

    from sb3_raif import RAIF
    from sb3_raif.common.presets import PRESET_GROUPS

    algo = RAIF if algo is None else algo
    fields = {name for names in PRESET_GROUPS.values() for name in names}
    # a subclass's own arguments and those it hands on to RAIF by keyword
    classes = [cls for cls in algo.__mro__ if issubclass(cls, RAIF)]
    own = {name for cls in classes for name in inspect.signature(cls).parameters}
    own -= {"policy", "env", "kwargs"}
    out: dict[str, Any] = {k: v for k, v in values.items() if k in own}
    preset = {k: v for k, v in values.items() if k not in own and k in fields}
    policy = {k: v for k, v in values.items() if k not in own and k not in fields}
    for key, extra in (("preset_kwargs", preset), ("policy_kwargs", policy)):
        if extra:
            out[key] = {**out.get(key, {}), **extra}
    return out
