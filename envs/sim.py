"""A thin PyBullet wrapper: one headless client per env, CALVIN's physics settings, TinyRenderer cameras."""

from __future__ import annotations

import atexit
import os
import sys
import weakref

import numpy as np

from envs.quiet import c_output_silenced

with c_output_silenced(stdout=False, stderr=True):  # its "pybullet build time: ..." banner, on stderr
    import pybullet
    from pybullet_utils import bullet_client

PHYSICS_HZ, CONTROL_HZ = 240, 30
SUBSTEPS = PHYSICS_HZ // CONTROL_HZ  # CALVIN's action_repeat = 8

# CALVIN's static camera (its conf/cameras/static.yaml; docs/design.md §6.1).
STATIC_CAMERA = dict(eye=(2.871459, -2.166602, 2.555160), target=(-0.026242, -0.030233, 0.392000),
                     up=(0.404140, 0.226298, 0.886262), fov=10.0, near=0.01, far=10.0)
GRIPPER_CAMERA = dict(fov=75.0, near=0.01, far=2.0)
MIN_RESOLUTION, MAX_RESOLUTION = 16, 512
RENDER_RESOLUTION = 200  # render()'s frames: CALVIN's static camera renders 200 x 200


class Client(bullet_client.BulletClient):
    """BulletClient that binds each pybullet function to its client id once, not on every call (~25% of a
    state-mode step went to BulletClient's per-call lookup)."""

    def __getattr__(self, name):
        attribute = super().__getattr__(name)
        if callable(attribute):
            self.__dict__[name] = attribute
        return attribute

    def disconnect(self) -> None:
        """Disconnect once and mark the client closed. BulletClient's ``__del__`` then has nothing left to do: run
        at interpreter exit with the connection open, it prints a traceback (its ``except pybullet.error`` names a
        module already torn down)."""
        if self._client >= 0:
            pybullet.disconnect(physicsClientId=self._client)
            self._client = -1


def _disconnect_if_alive(client_ref) -> None:
    client = client_ref()
    if client is not None:
        client.disconnect()


def make_client(gui: bool = False) -> Client:
    """A headless client, or with ``gui`` PyBullet's own window (``render_mode="human"``; needs a display)."""
    if gui and sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        raise ValueError("render_mode='human' opens PyBullet's GUI window, which needs a display, and DISPLAY is not "
                         "set; use render_mode='rgb_array' (frames as arrays) on a headless machine")
    with c_output_silenced(stdout=True):  # connecting with empty options prints "argv[0]=" on stdout
        client = Client(connection_mode=pybullet.GUI if gui else pybullet.DIRECT)
    # an env never closed (a worker process, a script that just ends) disconnects before the interpreter tears its
    # modules down, not in BulletClient's destructor after (see Client.disconnect)
    atexit.register(_disconnect_if_alive, weakref.ref(client))
    client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
    client.setTimeStep(1.0 / PHYSICS_HZ)
    client.setGravity(0, 0, -9.8)
    # The floor collides but is not drawn (TinyRenderer skips alpha 0; without a visual shape it would draw the
    # collision plane): a drawn floor fills every pixel and doubles the render time.
    floor = client.createMultiBody(0, client.createCollisionShape(pybullet.GEOM_PLANE), -1, (0, 0, 0))
    client.changeVisualShape(floor, -1, rgbaColor=(0, 0, 0, 0))
    return client


def check_resolution(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not (
        MIN_RESOLUTION <= value <= MAX_RESOLUTION
    ):
        raise ValueError(f"{name}={value!r}: camera resolution must be an int in [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
    return int(value)


class Camera:
    """A pinhole camera rendered with TinyRenderer (CPU); the projection is fixed, the view may move."""

    def __init__(self, client, resolution: int, fov: float, near: float, far: float):
        self.p, self.size = client, resolution
        self.projection = client.computeProjectionMatrixFOV(fov, 1.0, near, far)

    def render(self, eye, target, up) -> np.ndarray:
        view = self.p.computeViewMatrix(eye, target, up)
        _, _, rgba, _, _ = self.p.getCameraImage(
            self.size, self.size, view, self.projection, renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK, shadow=0,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(self.size, self.size, 4)[:, :, :3]
