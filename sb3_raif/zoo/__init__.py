"""rl-zoo3 runs of RAIF and the DreamerV3-style baseline, with this package's hyperparameter files.

``python -m sb3_raif.zoo train|enjoy [rl-zoo3 flags]`` is rl-zoo3's own ``train`` / ``enjoy`` with
``raif`` (:class:`~sb3_raif.RAIF`) and ``dreamer`` (:class:`~sb3_raif.Dreamer`) added to its algorithm
registry (as sbx extends it), ``--gym-packages sb3_raif`` implied and, for ``train``, the file
``hyperparams/<algo>.yml`` of this package as ``--conf-file`` unless one is given. Runs have rl-zoo3's
log layout (``logs/<algo>/<env>_<n>/``), so rl-zoo3's plotting scripts read them.

The hyperparameter files (installed with the package) have a block for every registered pixel id in
``raif.yml`` and ``dreamer.yml``, and for the pixel ids and their state twins in ``ppo.yml`` and
``sac.yml``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["ALGOS", "HYPERPARAMS_DIR", "hyperparams_block", "hyperparams_file", "register_algos"]

#: The folder of the hyperparameter files that come with the package.
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: Algorithms this package adds to rl-zoo3, by name.
ALGOS = ("raif", "dreamer")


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
        f"has {', '.join(known)} (pass --conf-file PATH, an rl-zoo3 style .yml)"
    )


def hyperparams_block(conf_file: str | Path, env_id: str) -> dict:
    """The block of ``env_id`` in an rl-zoo3 hyperparameter file (else its ``default`` block, or {})."""
    import yaml

    with open(conf_file) as handle:
        blocks = yaml.load(handle, Loader=yaml.UnsafeLoader) or {}
    return dict(blocks.get(env_id, blocks.get("default", {})) or {})


def register_algos() -> None:
    """Add ``raif`` and ``dreamer`` to rl-zoo3's algorithm registry (``rl_zoo3.ALGOS``), idempotent."""
    from rl_zoo3 import utils

    from sb3_raif.raif import RAIF, Dreamer

    utils.ALGOS.update({"raif": RAIF, "dreamer": Dreamer})
