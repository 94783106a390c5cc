"""Renders every registered pixel environment to one PNG contact sheet.

Usage: ``python -m sb3_raif.envs.showcase --out demo_output/env_contact_sheet.png``

One row per environment (after a few random steps from ``reset(seed=0)``), one column per camera.
"""

from __future__ import annotations

import argparse
import os

import cv2
import gymnasium as gym
import numpy as np
from tqdm import tqdm

import sb3_raif.envs  # noqa: F401  (registration)
from sb3_raif.envs.registration import pixel_env_ids

LABEL_WIDTH = 260


def env_images(env_id: str, steps: int = 15, seed: int = 0) -> list[tuple[str, np.ndarray]]:
    """(camera name, image) pairs of ``env_id`` after ``steps`` random actions."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            obs, _ = env.reset()
    env.close()
    return list(obs.items()) if isinstance(obs, dict) else [("image", obs)]


def contact_sheet(rows: list[tuple[str, list[tuple[str, np.ndarray]]]], scale: int = 2) -> np.ndarray:
    """Lay out labelled rows of images as one RGB image."""
    side = max(img.shape[0] for _, images in rows for _, img in images) * scale
    columns = max(len(images) for _, images in rows)
    sheet = np.full((len(rows) * (side + 4), LABEL_WIDTH + columns * (side + 4), 3), 255, np.uint8)
    for r, (env_id, images) in enumerate(rows):
        y = r * (side + 4)
        cv2.putText(
            sheet,
            env_id.split("/", 1)[1],
            (6, y + side // 2 + 5),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (0, 0, 0),
            1,
        )
        for c, (name, img) in enumerate(images):
            x = LABEL_WIDTH + c * (side + 4)
            sheet[y : y + side, x : x + side] = cv2.resize(img, (side, side), interpolation=cv2.INTER_NEAREST)
            cv2.putText(sheet, name, (x + 3, y + 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 0), 1)
    return sheet


def main(argv: list[str] | None = None) -> str:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="demo_output/env_contact_sheet.png")
    parser.add_argument("--ids", nargs="+", default=None, help="env ids (default: every pixel env)")
    args = parser.parse_args(argv)
    ids = args.ids or pixel_env_ids()
    rows = [(env_id, env_images(env_id)) for env_id in tqdm(ids, desc="rendering envs")]
    sheet = contact_sheet(rows)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    if not cv2.imwrite(args.out, sheet[..., ::-1]):
        raise OSError(f"could not write {args.out}")
    print(f"wrote {args.out} ({len(ids)} environments)")
    return args.out


if __name__ == "__main__":
    main()
