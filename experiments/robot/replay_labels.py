"""What a saved agent's replay holds: M and M+, their episodes, and the labels the R-AIF parts train on.

    python experiments/robot/replay_labels.py MODEL.zip BUFFER.pkl > replay.md

Per buffer (M, and M+ when the agent has one): rows and episodes; the share of rows that are the
expert's; the share that are success steps; the share with a positive and with a negative
preference rate ``rho`` (eq. 5: only ``rho > 0`` rows pull CRSPP towards their state, ``rho < 0``
push it away) and the mean ``|rho|``; the share with a positive actor-refresh weight (eq. 10: the
rows the actor imitates). Then the agent's own episodes in M: how many, how many with a success
step, and its first one. Works for any env the agent was trained on.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np

from sb3_raif.common.dual_buffer import RAIF_EXTRA_KEYS
from sb3_raif.report.saved_model import algorithm_of

COLUMNS = (
    "rows",
    "episodes",
    "expert rows",
    "success rows",
    "rho > 0",
    "rho < 0",
    "mean abs rho",
    "refresh > 0",
)


def episodes(is_first: np.ndarray, size: int) -> list[slice]:
    """The rows of each episode of a buffer written in order (one env, never wrapped)."""
    starts = [int(i) for i in np.flatnonzero(is_first[:size])] + [size]
    return [slice(a, b) for a, b in itertools.pairwise(starts)]


def read_labels(name: str, buffer) -> dict[str, np.ndarray | list[slice]]:
    """One buffer's per-row labels, read once: ``rho``, ``refresh_weight``, the ``expert`` and
    ``success`` masks, and its ``episodes`` (row slices)."""
    size = int(buffer.size())
    if buffer.n_envs != 1 or np.any(buffer.full):
        raise ValueError(f"{name}: expected one env's rows in order (n_envs 1, not wrapped)")
    column = {key: np.asarray(buffer.extras[key][:size, 0]) for key in RAIF_EXTRA_KEYS}
    return {
        "rho": column["rho"],
        "refresh_weight": column["refresh_weight"],
        "expert": column["is_expert"] > 0.5,
        "success": column["is_success"] > 0.5,
        "episodes": episodes(np.asarray(buffer.is_first[:size, 0]), size),
    }


def label_row(name: str, labels: dict) -> str:
    """A table row of one buffer's labels (:func:`read_labels`)."""
    rho = labels["rho"]
    size = len(rho)

    def share(mask: np.ndarray) -> str:
        return f"{100 * float(np.mean(mask)):.0f} %" if size else "-"

    cells = [
        name,
        str(size),
        str(len(labels["episodes"])),
        share(labels["expert"]),
        share(labels["success"]),
        share(rho > 0),
        share(rho < 0),
        f"{float(np.mean(np.abs(rho))):.2f}" if size else "-",
        share(labels["refresh_weight"] > 0),
    ]
    return "| " + " | ".join(cells) + " |"


def own_episodes(labels: dict) -> str:
    """How many of M's episodes are the agent's, and which of them reached a success step."""
    expert, success = labels["expert"], labels["success"]
    own = [s for s in labels["episodes"] if not expert[s].any()]
    solved = [i for i, s in enumerate(own) if success[s].any()]
    first = f"; the first is its episode {solved[0] + 1}" if solved else ""
    return f"The agent's own episodes in M: {len(own)}, {len(solved)} of them with a success step{first}."


def main(model_path: str, buffer_path: str) -> None:
    model = algorithm_of(model_path).load(model_path, device="cpu")
    model.load_replay_buffer(buffer_path)
    memory = model.replay_buffer
    print("| buffer | " + " | ".join(COLUMNS) + " |")
    print("|---" * (len(COLUMNS) + 1) + "|")
    labels = read_labels("M", memory)
    print(label_row("M", labels))
    positive = getattr(memory, "positive", None)
    if positive is not None:
        print(label_row("M+", read_labels("M+", positive)))
    print()
    print(own_episodes(labels))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model")
    parser.add_argument("buffer")
    args = parser.parse_args()
    main(args.model, args.buffer)
