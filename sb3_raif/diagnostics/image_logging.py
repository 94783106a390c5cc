"""TensorBoard pictures through SB3's logger: open-loop prediction videos and goal images.

Both callbacks draw a replayed window from the agent's replay buffer every ``log_freq`` calls (env
steps per env), with their own random generator so training batches stay as they would be without
them, and record SB3 :class:`~stable_baselines3.common.logger.Video` / ``Image`` values. SB3
writes them with the next log dump (``log_interval``), to the TensorBoard output only: pass
``tensorboard_log`` to the model (or ``--tensorboard-log`` to the zoo). Videos need ``moviepy``
1.x (``pip install sb3-raif[video]``), as TensorBoard's ``add_video`` does.

In an rl-zoo3 hyperparameter file::

    callback:
      - sb3_raif.diagnostics.image_logging.OpenLoopPredictionCallback: {log_freq: 2000}
      - sb3_raif.diagnostics.image_logging.PreferredImagesCallback: {log_freq: 2000}
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Image, Video

from sb3_raif.common.buffers import SequenceReplayBuffer, SequenceSamples
from sb3_raif.raif import visualization

#: SB3 output formats that cannot show pictures; the values go to TensorBoard only.
_NOT_TENSORBOARD = ("stdout", "log", "json", "csv")


def _require_moviepy() -> None:
    """TensorBoard's ``add_video`` prints a line and writes nothing without moviepy 1.x."""
    try:
        from moviepy import editor  # noqa: F401
    except ImportError as error:
        raise ImportError(
            "OpenLoopPredictionCallback writes TensorBoard videos, which need moviepy 1.x "
            "(`pip install 'sb3-raif[video]'` or `pip install 'moviepy<2'`)"
        ) from error


class _ReplayPictureCallback(BaseCallback):
    """Shared part: the frequency, the own generator, the checks and the replay window."""

    def __init__(self, log_freq: int, seed: int | None, verbose: int) -> None:
        super().__init__(verbose)
        if not isinstance(log_freq, (int, np.integer)) or log_freq < 1:
            raise ValueError(f"log_freq must be a positive int (calls between pictures), got {log_freq!r}")
        self.log_freq = int(log_freq)
        self.seed = seed
        self._rng = np.random.default_rng(seed)
        self.n_logged = 0

    def _init_callback(self) -> None:
        world_model = getattr(getattr(self.model, "policy", None), "world_model", None)
        if world_model is None:
            raise TypeError(
                f"{type(self).__name__} needs a RAIF or Dreamer model (a world model to decode), "
                f"got {type(self.model).__name__}"
            )
        if not world_model.image_keys:
            raise ValueError(f"{type(self).__name__} draws camera images; this model observes vectors only")

    def _window(self, batch_size: int, length: int) -> SequenceSamples | None:
        """``batch_size`` replayed windows of ``length`` rows, or ``None`` while there are none."""
        model: Any = self.model  # a RAIF or Dreamer (checked in _init_callback)
        buffer = model.replay_buffer
        if not isinstance(buffer, SequenceReplayBuffer):
            raise TypeError(
                f"{type(self).__name__} needs a SequenceReplayBuffer, got {type(buffer).__name__}"
            )
        length = min(length, buffer.buffer_size)
        if buffer.n_valid_windows(length) == 0:
            return None
        return buffer.sample(batch_size, length, rng=self._rng)

    def _on_step(self) -> bool:
        if self.n_calls % self.log_freq == 0 and self._log_pictures():
            self.n_logged += 1
        return True

    def _log_pictures(self) -> bool:
        raise NotImplementedError


class OpenLoopPredictionCallback(_ReplayPictureCallback):
    """Logs the world model's open-loop prediction of replayed sequences as TensorBoard videos.

    Per camera, one video ``open_loop/<camera>``: real frames (top), the model's frames (the
    posterior over ``context`` frames, then the prior driven by the recorded actions), and their
    difference (bottom, mid-grey = exact), ``n_sequences`` sequences side by side, as DreamerV3's
    ``openl`` report. Also the scalar ``open_loop/<camera>_mse``: the mean squared error of the
    predicted frames, in ``[0, 1]`` pixel units.

    :param log_freq: record every ``log_freq`` calls (env steps per env)
    :param n_sequences: replayed sequences per video
    :param length: frames per sequence (capped by the buffer's capacity)
    :param context: frames the model filters before it predicts open loop
    :param fps: frames per second of the video
    :param seed: seed of the callback's own generator that picks the sequences
    :param verbose: verbosity
    """

    def __init__(
        self,
        log_freq: int = 2000,
        n_sequences: int = 4,
        length: int = 50,
        context: int = 5,
        fps: int = 10,
        seed: int | None = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(log_freq, seed, verbose)
        if n_sequences < 1:
            raise ValueError(f"n_sequences must be >= 1, got {n_sequences}")
        if not 0 < context < length:
            raise ValueError(f"need 0 < context < length, got context={context}, length={length}")
        _require_moviepy()
        self.n_sequences, self.length, self.context, self.fps = n_sequences, length, context, fps

    def _log_pictures(self) -> bool:
        batch = self._window(self.n_sequences, self.length)
        if batch is None or batch.action.shape[1] <= self.context:
            return False
        policy: Any = self.model.policy
        parts = visualization.open_loop_prediction(
            policy, batch.obs, batch.action, batch.is_first, context=self.context
        )
        for camera, images in parts.items():
            frames = th.from_numpy(visualization.prediction_video(images))[None]  # (1, T, 3, H, W)
            self.logger.record(f"open_loop/{camera}", Video(frames, fps=self.fps), exclude=_NOT_TENSORBOARD)
            predicted = slice(self.context, None)
            error = (images["model"][:, predicted].astype(np.float32) - images["truth"][:, predicted]) / 255.0
            self.logger.record(f"open_loop/{camera}_mse", float(np.mean(error**2)))
        return True


class PreferredImagesCallback(_ReplayPictureCallback):
    """Logs CRSPP's goal images beside the observations of a replayed sequence (Figure 3).

    Per camera, one image ``preferences/<camera>``: ``frames`` evenly spaced observations of a
    replayed window (top) and the preferred images CRSPP gives for them (bottom), see
    :func:`sb3_raif.raif.visualization.preferred_images` for the modes.

    :param log_freq: record every ``log_freq`` calls (env steps per env)
    :param length: rows of the replayed window (capped by the buffer's capacity)
    :param frames: columns of the image
    :param mode: ``"posterior"`` (a goal per observation), ``"ahead"`` (the preference rollout
        ``imagination_horizon`` steps ahead of each observation) or ``"open_loop"`` (the
        preference rollout after ``context`` steps, as the authors' report)
    :param context: observations filtered before the rollout (``"open_loop"``)
    :param seed: seed of the callback's own generator that picks the window
    :param verbose: verbosity
    """

    def __init__(
        self,
        log_freq: int = 2000,
        length: int = 64,
        frames: int = 10,
        mode: str = "posterior",
        context: int = 5,
        seed: int | None = 0,
        verbose: int = 0,
    ) -> None:
        super().__init__(log_freq, seed, verbose)
        if mode not in visualization.PREFERENCE_MODES:
            raise ValueError(f"mode must be one of {visualization.PREFERENCE_MODES}, got {mode!r}")
        if frames < 1 or length < 2:
            raise ValueError(f"need frames >= 1 and length >= 2, got frames={frames}, length={length}")
        self.length, self.frames, self.mode, self.context = length, frames, mode, context

    def _init_callback(self) -> None:
        super()._init_callback()
        if getattr(self.model.policy, "crspp", None) is None:
            raise ValueError("PreferredImagesCallback needs CRSPP: this model was built with use_crspp=False")

    def _log_pictures(self) -> bool:
        batch = self._window(1, self.length)
        if batch is None or (self.mode == "open_loop" and batch.action.shape[1] <= self.context):
            return False
        model: Any = self.model  # a RAIF (checked at init)
        policy = model.policy
        obs = {k: v[0] for k, v in batch.obs.items()} if isinstance(batch.obs, dict) else batch.obs[0]
        goals = visualization.preferred_images(
            policy, obs, batch.is_first[0], mode=self.mode, context=self.context,
            horizon=model.imagination_horizon,
        )  # fmt: skip
        inputs = policy.world_model.preprocess(obs)
        for camera, goal in goals.items():
            strip = visualization.image_strip(
                [visualization.frames_hwc(inputs[camera]), goal], frames=self.frames
            )
            self.logger.record(f"preferences/{camera}", Image(strip, "HWC"), exclude=_NOT_TENSORBOARD)
        return True
