"""robosuite Door and Lift with a Panda arm, four cameras and sparse reward (paper appendix G).

robosuite is not a gymnasium env, and its own ``GymWrapper`` reports the horizon as a termination and
drops the info dict, so :class:`RobosuiteTask` adapts it directly: ``ignore_done=True`` (the outer
``TimeLimit`` owns the episode length), success from ``env._check_success()``, the low-dimensional
state from robosuite's observables. Images come from our own renderer on robosuite's MuJoCo model:
robosuite's camera observables are about 4x slower and upside down.

:func:`scripted_policy` gives Lift a scripted expert over the state twin's flat state.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_raif.envs.registration import ROBOSUITE_TASKS
from sb3_raif.envs.wrappers import (
    CheckedAction,
    EpisodeSuccess,
    MultiCameraObservation,
    SparseReward,
    SuccessInfo,
)

#: robosuite's own camera names; the model defines them for every manipulation task.
DEFAULT_CAMERAS = {name: name for name in ("birdview", "agentview", "sideview", "frontview")}
CONTROL_FREQ = 20


class RobosuiteTask(gym.Env):
    """A robosuite manipulation task as a gymnasium env with a flat state observation.

    :param task: robosuite environment name (``"Door"``, ``"Lift"``, ...)
    :param robots: robot name
    :param reward_shaping: robosuite's dense reward (state twins) instead of its sparse one
    :param control_freq: control frequency in Hz
    :param horizon: robosuite horizon (only sizes its internal counters; done is ignored)
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        task: str,
        robots: str = "Panda",
        reward_shaping: bool = False,
        control_freq: int = CONTROL_FREQ,
        horizon: int = 500,
    ):
        import robosuite
        from robosuite.controllers import load_composite_controller_config

        # Panda's default composite controller drives the arm with OSC_POSE (the paper's setting).
        controller = load_composite_controller_config(robot=robots)
        self._env = robosuite.make(
            task,
            robots=robots,
            controller_configs=controller,
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            use_object_obs=True,
            reward_shaping=reward_shaping,
            control_freq=control_freq,
            horizon=horizon,
            ignore_done=True,
            # Keep one MuJoCo model across resets, so the renderer and its GL context stay valid.
            hard_reset=False,
        )
        obs = self._env.reset()
        self._keys = [k for k in ("robot0_proprio-state", "object-state") if k in obs]
        n = self._flatten(obs).shape[0]
        self.observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float32)
        low, high = self._env.action_spec
        self.action_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.task = task

    @property
    def model(self):
        """The raw ``mujoco.MjModel`` (for rendering)."""
        return self._env.sim.model._model

    @property
    def data(self):
        """The raw ``mujoco.MjData`` (for rendering)."""
        return self._env.sim.data._data

    @property
    def robosuite_env(self):
        """The wrapped robosuite environment."""
        return self._env

    def _flatten(self, obs: dict) -> np.ndarray:
        return np.concatenate([np.ravel(obs[k]) for k in self._keys]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            # Placement samplers and robot init noise hold references to env.rng: reseed it in place.
            self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state
        obs = self._env.reset()
        return self._flatten(obs), {}

    def step(self, action):
        obs, reward, _done, info = self._env.step(np.asarray(action, dtype=np.float64))
        return self._flatten(obs), float(reward), False, False, dict(info)

    def close(self) -> None:
        self._env.close()


def _success(env: gym.Env, _obs: np.ndarray, _info: dict) -> bool:
    base: Any = env.unwrapped
    return bool(base.robosuite_env._check_success())


def make_robosuite(
    task: str,
    image_size: int = 64,
    cameras: dict | None = None,
    state: bool = False,
    render_mode: str | None = None,
    robots: str = "Panda",
) -> gym.Env:
    """Build robosuite ``Door`` or ``Lift`` as an R-AIF environment (20 Hz; 500 agent steps when registered).

    Pixel env: Dict of the four cameras birdview, agentview, sideview, frontview; reward 1 on success,
    else 0; continues after success. State twin: the flat state and robosuite's shaped reward.

    :param task: ``"Door"`` or ``"Lift"``
    :param image_size: side of the square camera images (a multiple of 16)
    :param cameras: observation key -> robosuite camera name or :class:`FreeCamera`
    :param state: build the state twin
    :param render_mode: ``None`` or ``"rgb_array"``
    :param robots: robosuite robot name
    """
    if task not in ROBOSUITE_TASKS:
        raise ValueError(f"unknown robosuite task {task!r}; valid tasks are: {', '.join(ROBOSUITE_TASKS)}")
    env: gym.Env = RobosuiteTask(task, robots=robots, reward_shaping=state)
    env = SuccessInfo(env, _success)
    if not state:
        env = SparseReward(env, success_reward=1.0, failure_reward=0.0)
        env = MultiCameraObservation(
            env,
            cameras or DEFAULT_CAMERAS,
            image_size=image_size,
            render_mode=render_mode,
            # robosuite keeps collision meshes in geom group 0; its own renderer hides them too.
            hidden_geom_groups=(0,),
        )
    return CheckedAction(EpisodeSuccess(env))


# -- the scripted Lift expert over the state twin's flat state -------------------------------------
#: Where Panda's end effector, finger joints and the cube sit in Lift's flat state (the proprio
#: observables, then the object's), and how high the table top is (robosuite's Lift: 0.8 m).
_EEF, _FINGERS, _CUBE = slice(35, 38), slice(46, 48), slice(50, 53)
_TABLE_TOP = 0.8


def lift_expert(state: np.ndarray, hover: float = 0.1, hold_height: float = 0.2) -> np.ndarray:
    """robosuite Lift: over the cube with the gripper open, down to it, close, lift.

    Stateless: the phase follows from the end effector's offset to the cube and the fingers' width
    (open about 0.08 m, closed on the cube about 0.04). Position deltas through the OSC_POSE
    controller (an action of 1 moves 5 cm a step), orientation held.

    :param state: the state twin's ``(60,)`` state
    :param hover: height (m) above the cube to align over it
    :param hold_height: height (m) above the table at which the lifted cube is held
    :return: ``(7,)`` float32 action (position, orientation deltas, gripper: -1 open, 1 closed)
    """
    eef, cube = state[_EEF], state[_CUBE]
    width = float(state[_FINGERS][0] - state[_FINGERS][1])
    action = np.zeros(7, np.float32)
    offset = cube - eef
    if width < 0.06 and float(np.linalg.norm(offset)) < 0.02:  # holding it: lift, then hold
        action[2] = 1.0 if cube[2] < _TABLE_TOP + hold_height else 0.0
        action[6] = 1.0
        return action
    action[6] = -1.0
    if float(np.linalg.norm(offset[:2])) > 0.01:  # over the cube first
        action[:3] = np.clip(10.0 * (cube + np.array([0.0, 0.0, hover]) - eef), -1.0, 1.0)
    elif offset[2] < -0.005:  # aligned: down to it
        action[:3] = np.clip(10.0 * offset, -1.0, 1.0)
    else:  # at the cube: close
        action[6] = 1.0
    return action


# -- the scripted Door expert over the state twin's flat state -------------------------------------
#: Where the end effector's orientation, the handle, the hinge angle and the handle's (lever's) angle
#: sit in Door's flat state (the proprio observables, then the object's: door, handle, hinge angle,
#: door and handle relative to the hand, handle angle).
_EEF_QUAT, _HANDLE, _HINGE, _HANDLE_ANGLE = slice(38, 42), slice(53, 56), 56, 63


def _down_turned_quat() -> np.ndarray:
    """The hand pointing down (robosuite's start) turned a quarter about z, so that the fingers
    close across the horizontal lever instead of landing on it (``x, y, z, w``)."""
    import robosuite.utils.transform_utils as T

    return T.quat_multiply(T.axisangle2quat(np.array([0.0, 0.0, np.pi / 2])), np.array([1.0, 0.0, 0.0, 0.0]))


_DOOR_GRIP = _down_turned_quat()


def _rotation_to(target: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """The axis-angle rotation (world frame) from ``quat`` to ``target``, the shorter way round."""
    import robosuite.utils.transform_utils as T

    delta = T.quat_multiply(target, T.quat_inverse(quat))
    return T.quat2axisangle(-delta if delta[3] < 0 else delta)


def door_expert(
    state: np.ndarray, hover: float = 0.08, pull_offset: float = 0.11, pull_speed: float = 0.5
) -> np.ndarray:
    """robosuite Door: above the lever with the hand turned across it, down onto the lever (which
    presses it down and releases the latch), then pull the door open towards the robot.

    Stateless: the phase follows from the lever's and the hinge's angles and the hand's offset to the
    handle. While pulling, the hand keeps ``pull_offset`` to the handle's side along x (where its
    fingers catch the pressed lever), follows the handle's height and moves towards the robot at
    ``pull_speed`` (a full-speed pull loses the lever as the door swings). Position deltas through the
    OSC_POSE controller (an action of 1 moves 5 cm a step), orientation steered to the turned grip.

    :param state: the state twin's ``(64,)`` state
    :param hover: height (m) above the handle at which the hand aligns over it
    :param pull_offset: the hand's offset (m) along -x from the handle while pulling
    :param pull_speed: the pull's y action (towards the robot)
    :return: ``(7,)`` float32 action (position, orientation deltas, gripper: -1 open, 1 closed)
    """
    eef, handle = state[_EEF], state[_HANDLE]
    hinge, lever = float(state[_HINGE]), float(state[_HANDLE_ANGLE])
    action = np.zeros(7, np.float32)
    turn = _rotation_to(_DOOR_GRIP, state[_EEF_QUAT])
    action[3:6] = np.clip(3.0 * turn, -1.0, 1.0)
    if hinge > 0.02 or (lever > 1.0 and eef[2] < handle[2] + 0.01):  # latch open, hand at the lever
        pull = [10.0 * (handle[0] - pull_offset - eef[0]), pull_speed, 10.0 * (handle[2] - eef[2])]
        action[:3] = np.clip(pull, -1.0, 1.0)
        action[6] = 1.0
        return action
    over = float(np.abs(eef[:2] - handle[:2]).max()) < 0.01 and float(np.linalg.norm(turn)) < 0.1
    # Once the lever moves its handle swings away along x: keep going down, do not re-align.
    target = handle if lever > 0.1 or over else handle + np.array([0.0, 0.0, hover])
    action[:3] = np.clip(10.0 * (target - eef), -1.0, 1.0)
    action[6] = -1.0
    return action


#: the flat state's length of each task's state twin
STATE_SHAPES = {"Lift": (60,), "Door": (64,)}

#: Where each task's flat state (the state twin's observation, ``info["state"]`` of the pixel env)
#: holds the parts its scripted expert reads: positions in m, angles in rad.
STATE_PARTS: dict[str, dict[str, slice | int]] = {
    "Lift": {"eef": _EEF, "fingers": _FINGERS, "cube": _CUBE},
    "Door": {"eef": _EEF, "eef_quat": _EEF_QUAT, "handle": _HANDLE, "hinge": _HINGE, "lever": _HANDLE_ANGLE},
}


def scripted_policy(task: str):
    """The scripted expert of a robosuite task (``state -> action``): :func:`lift_expert` for Lift,
    :func:`door_expert` for Door."""
    experts = {"Lift": lift_expert, "Door": door_expert}
    if task not in experts:
        raise ValueError(f"robosuite {task!r} has no scripted expert; these have: {', '.join(experts)}")
    return experts[task]
