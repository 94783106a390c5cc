"""Fast offscreen MuJoCo rendering of several cameras into small uint8 images.

MuJoCo's default offscreen settings (multisampling, shadows, reflections, skybox) cost 4-12x at
64x64 on a CPU renderer and add nothing an agent can use, so they are switched off here. One
:class:`mujoco.Renderer` serves every camera of an environment.
"""

from __future__ import annotations

import atexit
import weakref
from collections.abc import Mapping
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class FreeCamera:
    """A camera placed by orbit parameters around a point, independent of the model's own cameras.

    :param distance: distance from ``lookat`` (metres)
    :param azimuth: horizontal angle (degrees, MuJoCo convention)
    :param elevation: vertical angle (degrees; negative looks down)
    :param lookat: the point the camera looks at (world frame)
    """

    distance: float
    azimuth: float
    elevation: float
    lookat: tuple[float, float, float]


#: A camera is either a free camera or the name of a camera defined in the model.
CameraSpec = FreeCamera | str

# Renderers still open at interpreter exit would be freed by the garbage collector after EGL itself
# is torn down, which prints EGL errors. MuJoCo registers its EGL teardown with atexit when the first
# context is made; our hook is registered after that, so (atexit runs last-in first-out) it closes
# the open renderers while EGL is still alive.
_OPEN_RENDERERS: weakref.WeakSet = weakref.WeakSet()
_hook_registered = False


def _close_open_renderers() -> None:
    for renderer in list(_OPEN_RENDERERS):
        renderer.close()


def _track(renderer: MultiCameraRenderer) -> None:
    global _hook_registered
    _OPEN_RENDERERS.add(renderer)
    if not _hook_registered:
        atexit.register(_close_open_renderers)
        _hook_registered = True


def model_camera_names(model: mujoco.MjModel) -> list[str]:
    """Names of the cameras defined in a MuJoCo model."""
    return [model.camera(i).name for i in range(model.ncam)]


def check_cameras(model: mujoco.MjModel, cameras: Mapping[str, CameraSpec]) -> None:
    """Raise a clear error for camera specs that this model cannot render."""
    if not cameras:
        raise ValueError("cameras must name at least one camera")
    available = model_camera_names(model)
    for key, spec in cameras.items():
        if isinstance(spec, str):
            if spec not in available:
                raise ValueError(
                    f"camera {key!r}: the model has no camera named {spec!r}; "
                    f"its cameras are {available}, or pass a FreeCamera(distance, azimuth, elevation, lookat)"
                )
        elif not isinstance(spec, FreeCamera):
            raise TypeError(
                f"camera {key!r}: expected a FreeCamera or the name of a model camera, "
                f"got {type(spec).__name__}"
            )


class MultiCameraRenderer:
    """Renders a fixed set of cameras of one MuJoCo model into ``height x width x 3`` uint8 images.

    :param model: the MuJoCo model (its ``vis.quality.offsamples`` is set to 0)
    :param cameras: output key -> camera spec
    :param height: image height in pixels
    :param width: image width in pixels
    :param hidden_geom_groups: geom groups not to draw (robosuite keeps collision meshes in group 0)
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: Mapping[str, CameraSpec],
        height: int,
        width: int,
        hidden_geom_groups: tuple[int, ...] = (),
    ):
        check_cameras(model, cameras)
        self.model = model
        # Multisampling is the largest single cost of small offscreen renders; the antialiasing it
        # buys is invisible at 64x64.
        model.vis.quality.offsamples = 0
        self._renderer = mujoco.Renderer(model, height, width)
        _track(self)
        self._option = mujoco.MjvOption()
        for group in hidden_geom_groups:
            self._option.geomgroup[group] = 0
        self._cameras: dict[str, mujoco.MjvCamera | str] = {}
        for key, spec in cameras.items():
            if isinstance(spec, FreeCamera):
                cam = mujoco.MjvCamera()
                cam.type = mujoco.mjtCamera.mjCAMERA_FREE
                cam.distance = spec.distance
                cam.azimuth = spec.azimuth
                cam.elevation = spec.elevation
                cam.lookat[:] = spec.lookat
                self._cameras[key] = cam
            else:
                self._cameras[key] = spec

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """Render every camera for the current state of ``data``."""
        images = {}
        scene = self._renderer.scene
        for key, cam in self._cameras.items():
            self._renderer.update_scene(data, camera=cam, scene_option=self._option)
            # update_scene re-enables the scene's render flags; these three are costly and cosmetic.
            scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0
            images[key] = self._renderer.render()
        return images

    def close(self) -> None:
        """Release the GL context (idempotent)."""
        self._renderer.close()
        _OPEN_RENDERERS.discard(self)
