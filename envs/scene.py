"""CALVIN's play table, built from primitives: drawer, sliding door, button + LED, switch + bulb, three blocks.

One table body carries every articulated part as a link, as CALVIN's table URDF does, so that the oracles'
contact conditions (table uid, ``base_link`` / ``plank_link`` / ``drawer_link``) read the same. The light logic
follows ``calvin_env/scene/objects/{button,switch,light}.py`` at HEAD: each rising edge of the button past its
midpoint toggles the LED; the bulb is on while the switch is past half its travel.
"""

from __future__ import annotations

import numpy as np

from envs.scene_configs import BLOCK_COLORS, BLOCK_SIZES, BLOCKS, SPAWN_Y, SceneConfig
from envs.urdf import UrdfBuilder

TABLE_TOP = 0.44
PLANK_TOP = 0.441
# Resting block centres, 1e-5 m into their support as in CALVIN's slots (0.45999, 0.46099): PyBullet reports no
# contact at zero penetration, and the oracles need the start contact with the table top or the cabinet floor.
BLOCK_Z = 0.46 - 1e-5
SLIDER_BLOCK_Z = PLANK_TOP + 0.02 - 1e-5  # on the cabinet floor
DRAWER_MAX, BUTTON_MAX, SWITCH_MAX = 0.22, 0.02, 0.088
BUTTON_PRESSED, SWITCH_ON = 0.01, 0.044  # midpoints of their travel
JOINT_FRICTION_FORCE = 4.0  # CALVIN's velocity/position motors on doors, button and switch
SWITCH_AXIS = (0.0, 0.5, 0.8660254)  # tilted 30 deg from vertical (CALVIN: rpy 2.618 about x); +q pushes it up
LED_ON, BULB_ON, LIGHT_OFF = (0, 1, 0, 1), (1, 1, 0, 1), (1, 1, 1, 1)
CABINET_Y = (0.03, 0.16)  # front and back of the sliding cabinet's compartments
CABINET_TOP = 0.62  # roof 0.62-0.64: tall enough for a tilted hand to reach a block inside
# Link-local geometry the scripted experts aim at (centre, full size), shared with the URDF below.
DRAWER_SIZE = (0.45, 0.33, 0.11)  # w, d, h of the tray
DRAWER_KNOB = ((0.0, -DRAWER_SIZE[1] / 2 - 0.03, 0.03), (0.02, 0.06, 0.02))  # sticks out 6 cm toward the robot
SLIDE_HANDLE_SIZE = (0.016, 0.025, 0.05)  # on the door's front; its x offset depends on the scene
SWITCH_LEVER = ((0.0, -0.0175, 0.0), (0.03, 0.035, 0.02))
SWITCH_COLUMN_TOP = 0.50  # low, so that a hand pushing the lever passes above it
BUTTON_TOP = (0.0, 0.0, 0.01)  # top face of the button's cylinder (0.02 long, centred on its link frame)
ARTICULATED = ("base__slide", "base__drawer", "base__button", "base__switch")  # scene_obs[0:4] order
LAYOUT_PARTS = ("drawer_handle", "slide_handle", "button_top", "switch_lever", "led", "lightbulb")
"""The parts ``PlayTable.layout_observation()`` reports, in its order: the world position (x, y, z) of each, 18
numbers. Drawer handle: the knob's centre (moves with the drawer); slide handle: the sliding door's handle centre
(moves with the door); button top: its top face's centre (moves down as it is pressed); switch lever: the lever's
centre (moves with the switch); LED and light bulb: their centres (fixed). Where they stand differs between scenes
A-D (envs/scene_configs.py), which CALVIN's ``scene_obs`` never says. Orientations are left out: every part's
link frame is the world's in all four scenes (the table stands at the origin unrotated, every joint of
``build_table_urdf`` has rpy 0 and the prismatic joints only translate; the switch's tilted axis moves the lever
along a slant without turning it), and each part's shape is the same in every scene."""
BLOCK_FRICTION = dict(lateralFriction=0.7, spinningFriction=0.001)


def _rgba(rgb) -> tuple:
    return tuple(c / 255 for c in rgb) + (1.0,)


def _box_between(lo, hi, rgba):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return ("box", (lo + hi) / 2, hi - lo, rgba)


def build_table_urdf(cfg: SceneConfig) -> UrdfBuilder:
    body, wood, dark = _rgba(cfg.body_rgb), _rgba(cfg.drawer_rgb), (0.05, 0.05, 0.05, 1)
    grey = (0.4, 0.4, 0.4, 1)
    left, right = cfg.compartment_center("slider_left"), cfg.compartment_center("slider_right")
    cab_lo, cab_hi = left - 0.14, right + 0.14
    y0, y1 = CABINET_Y
    sx, sy, sz = cfg.switch
    base = [
        _box_between((-0.44, -0.18, TABLE_TOP - 0.04), (0.44, 0.18, TABLE_TOP), body),  # table top
        *[_box_between((x - 0.02, y - 0.02, 0.0), (x + 0.02, y + 0.02, TABLE_TOP - 0.04), body)
          for x in (-0.42, 0.42) for y in (-0.16, 0.16)],  # legs
        _box_between((cab_lo, y0, TABLE_TOP), (cab_lo + 0.02, y1, CABINET_TOP), body),  # cabinet walls
        _box_between((cab_hi - 0.02, y0, TABLE_TOP), (cab_hi, y1, CABINET_TOP), body),
        _box_between(((left + right) / 2 - 0.01, y0, TABLE_TOP), ((left + right) / 2 + 0.01, y1, CABINET_TOP), body),
        _box_between((cab_lo, y0, CABINET_TOP), (cab_hi, y1, CABINET_TOP + 0.02), body),  # cabinet roof
        _box_between((-0.44, y1, TABLE_TOP), (0.44, 0.18, 0.64), body),  # back wall carrying LED and bulb
        _box_between((sx - 0.04, 0.075, TABLE_TOP), (sx + 0.04, y1, SWITCH_COLUMN_TOP), body),  # switch column
        _box_between((cfg.button[0] - 0.035, cfg.button[1] - 0.035, TABLE_TOP),
                     (cfg.button[0] + 0.035, cfg.button[1] + 0.035, TABLE_TOP + 0.006), grey),  # button base
        _box_between((cfg.drawer_x - 0.245, -0.16, TABLE_TOP - 0.16), (cfg.drawer_x - 0.235, 0.16, TABLE_TOP - 0.04),
                     body),  # drawer housing sides
        _box_between((cfg.drawer_x + 0.235, -0.16, TABLE_TOP - 0.16), (cfg.drawer_x + 0.245, 0.16, TABLE_TOP - 0.04),
                     body),
    ]
    urdf = UrdfBuilder(f"calvin_table_{cfg.name}")
    urdf.link("base_link", base)
    # Plank: the cabinet floor, 1 mm above the table top so that blocks in the cabinet touch it, not base_link.
    urdf.link("plank_link", [_box_between((cab_lo + 0.02, y0, TABLE_TOP), (cab_hi - 0.02, y1, PLANK_TOP), body)])
    urdf.joint("base__plank", "fixed", "base_link", "plank_link", (0, 0, 0))
    # Sliding door, in front of the cabinet; covers the right compartment at q = 0 and moves toward -x.
    door_dx = slide_handle_center(cfg)[0]
    urdf.link("slide_link", [
        _box_between((door_dx - 0.13, -0.005, -0.055), (door_dx + 0.13, 0.005, 0.055), wood),
        ("box", slide_handle_center(cfg), SLIDE_HANDLE_SIZE, grey),
    ], mass=1.54, inertia=(0.01, 0.01, 0.01))
    urdf.joint("base__slide", "prismatic", "base_link", "slide_link", (cfg.slide_x, y0 - 0.01, 0.50),
               axis=(-1, 0, 0), limits=(0, cfg.slide_max))
    # Drawer: an open tray under the table top; +q pulls it toward the robot (-y).
    (w, d, h), t = DRAWER_SIZE, 0.01
    floor = TABLE_TOP - 0.045 - h
    urdf.link("drawer_link", [
        _box_between((-w / 2, -d / 2, 0), (w / 2, d / 2, t), wood),
        _box_between((-w / 2, -d / 2, 0), (w / 2, -d / 2 + t, h - 0.01), wood),  # front wall
        _box_between((-w / 2, d / 2 - t, 0), (w / 2, d / 2, h - 0.01), wood),
        _box_between((-w / 2, -d / 2, 0), (-w / 2 + t, d / 2, h - 0.01), wood),
        _box_between((w / 2 - t, -d / 2, 0), (w / 2, d / 2, h - 0.01), wood),
        ("box", *DRAWER_KNOB, grey),
    ], mass=4.23, inertia=(0.05, 0.05, 0.05))
    urdf.joint("base__drawer", "prismatic", "base_link", "drawer_link", (cfg.drawer_x, -0.18 + d / 2, floor),
               axis=(0, -1, 0), limits=(0, DRAWER_MAX))
    urdf.link("button_link", [("cylinder", (0, 0, 0), (0.022, 2 * BUTTON_TOP[2]), dark)], mass=0.154,
              inertia=(1e-4,) * 3)
    urdf.joint("base__button", "prismatic", "base_link", "button_link", cfg.button, axis=(0, 0, -1),
               limits=(0, BUTTON_MAX))
    urdf.link("switch_link", [("box", *SWITCH_LEVER, grey)],
              mass=0.239, inertia=(1e-4,) * 3)
    urdf.joint("base__switch", "prismatic", "base_link", "switch_link", (sx, 0.075, sz), axis=SWITCH_AXIS,
               limits=(0, SWITCH_MAX))
    led_x, led_y = cfg.led_xy
    bulb_x, bulb_y = cfg.bulb_xy
    urdf.link("led_link", [("box", (0, 0, 0), (0.05, 0.012, 0.02), LIGHT_OFF)], visual_only=(0,))
    urdf.joint("base__led", "fixed", "base_link", "led_link", (led_x, y1 - 0.006, 0.648))
    urdf.link("light_link", [("box", (0, 0, 0), (0.04, 0.04, 0.04), LIGHT_OFF)], visual_only=(0,))
    urdf.joint("base__light", "fixed", "base_link", "light_link", (bulb_x, bulb_y, 0.648))
    return urdf


def slide_handle_center(cfg: SceneConfig) -> tuple[float, float, float]:
    """Door handle centre in the slide link's frame: over the right compartment at q = 0."""
    return (cfg.compartment_center("slider_right") - cfg.slide_x, -0.005 - SLIDE_HANDLE_SIZE[1] / 2, 0.0)


def block_urdf(color: str, size: str) -> UrdfBuilder:
    urdf = UrdfBuilder(f"block_{color}_{size}")
    # 1 kg and inertia diag(1, 1, 1), as in CALVIN's block URDFs.
    urdf.link("base_link", [("box", (0, 0, 0), BLOCK_SIZES[size], BLOCK_COLORS[color])], mass=1.0, inertia=(1, 1, 1))
    return urdf


class PlayTable:
    """The table, its articulated parts and lights, and the blocks, in one PyBullet client."""

    def __init__(self, bullet, cfg: SceneConfig):
        self.p, self.cfg = bullet, cfg
        self.uid = bullet.loadURDF(str(build_table_urdf(cfg).write()), (0, 0, 0), useFixedBase=True)
        self.links = {"base_link": -1}
        self.joints = {}
        for j in range(bullet.getNumJoints(self.uid)):
            info = bullet.getJointInfo(self.uid, j)
            self.links[info[12].decode()] = j
            self.joints[info[1].decode()] = j
        self._articulated = [self.joints[name] for name in ARTICULATED]
        self.blocks = {}
        for color in BLOCKS:
            uid = bullet.loadURDF(str(block_urdf(color, cfg.block_sizes[color]).write()), (0, 0, 1))
            bullet.changeDynamics(uid, -1, **BLOCK_FRICTION)
            self.blocks[f"block_{color}"] = uid
        # LAYOUT_PARTS -> (link, point in the link's frame)
        self.part_points = {
            "drawer_handle": ("drawer_link", DRAWER_KNOB[0]),
            "slide_handle": ("slide_link", slide_handle_center(cfg)),
            "button_top": ("button_link", BUTTON_TOP),
            "switch_lever": ("switch_link", SWITCH_LEVER[0]),
            "led": ("led_link", (0.0, 0.0, 0.0)),
            "lightbulb": ("light_link", (0.0, 0.0, 0.0)),
        }
        self.lights = {"lightbulb": 0, "led": 0}
        self._button_was_pressed = False
        self._apply_joint_friction()

    def _apply_joint_friction(self) -> None:
        # Doors and switch: a zero-velocity motor acts as friction. Button: a position motor returns it to 0.
        for name in ("base__slide", "base__drawer", "base__switch"):
            self.p.setJointMotorControl2(self.uid, self.joints[name], self.p.VELOCITY_CONTROL, targetVelocity=0,
                                         force=JOINT_FRICTION_FORCE)
        self.p.setJointMotorControl2(self.uid, self.joints["base__button"], self.p.POSITION_CONTROL,
                                     targetPosition=0, force=JOINT_FRICTION_FORCE)

    def articulation(self) -> dict[str, float]:
        """Positions of the slider, drawer, button and switch, read in one call."""
        states = self.p.getJointStates(self.uid, self._articulated)
        return dict(zip(ARTICULATED, (s[0] for s in states)))

    # --- where the parts are ------------------------------------------------------------------------------------
    def link_point(self, link: str, local) -> np.ndarray:
        """World position of a point given in a table link's frame (the URDF joint frame, which moves with q)."""
        state = self.p.getLinkState(self.uid, self.links[link], computeForwardKinematics=True)
        pos, _ = self.p.multiplyTransforms(state[4], state[5], local, (0, 0, 0, 1))
        return np.array(pos)

    def part_position(self, part: str) -> np.ndarray:
        """Current world position of one of ``LAYOUT_PARTS`` (float64, 3)."""
        return self.link_point(*self.part_points[part])

    def layout_observation(self) -> np.ndarray:
        """The world positions of ``LAYOUT_PARTS``, in that order (float64, 18): what a frozen perception module
        would report of the table's layout. Not CALVIN's; the env's ``layout_obs=True`` adds it."""
        return np.concatenate([self.part_position(part) for part in LAYOUT_PARTS])

    # --- lights ------------------------------------------------------------------------------------------------
    def update_lights(self) -> None:
        """Run after each env step's physics (CALVIN's scene.step())."""
        q = self.articulation()
        pressed = q["base__button"] > BUTTON_PRESSED
        if pressed and not self._button_was_pressed:
            self._set_light("led", 1 - self.lights["led"])
        self._button_was_pressed = pressed
        bulb = int(q["base__switch"] > SWITCH_ON)
        if bulb != self.lights["lightbulb"]:
            self._set_light("lightbulb", bulb)

    def _set_light(self, name: str, state: int) -> None:
        self.lights[name] = int(state)
        link = self.links["led_link" if name == "led" else "light_link"]
        color = (LED_ON if name == "led" else BULB_ON) if state else LIGHT_OFF
        self.p.changeVisualShape(self.uid, link, rgbaColor=color)

    # --- state -------------------------------------------------------------------------------------------------
    def reset(self, scene_obs: np.ndarray) -> None:
        """Set doors, button, switch, lights and blocks from CALVIN's 24-D scene_obs."""
        for i, name in enumerate(ARTICULATED):
            self.p.resetJointState(self.uid, self.joints[name], float(scene_obs[i]))
        # CALVIN HEAD: lights first, then the button is synced to its own position (no toggle on the first step).
        self._set_light("lightbulb", int(scene_obs[4] > 0.5))
        self._set_light("led", int(scene_obs[5] > 0.5))
        self._button_was_pressed = scene_obs[2] > BUTTON_PRESSED
        for k, color in enumerate(BLOCKS):
            pose = scene_obs[6 + 6 * k: 12 + 6 * k]
            uid = self.blocks[f"block_{color}"]
            self.p.resetBasePositionAndOrientation(uid, pose[:3], self.p.getQuaternionFromEuler(pose[3:]))
            self.p.resetBaseVelocity(uid, (0, 0, 0), (0, 0, 0))

    def observation(self) -> np.ndarray:
        """CALVIN's scene_obs: slider, drawer, button, switch, bulb, LED, then red, blue, pink (xyz, Euler)."""
        obs = list(self.articulation().values()) + [self.lights["lightbulb"], self.lights["led"]]
        for color in BLOCKS:
            pos, orn = self.p.getBasePositionAndOrientation(self.blocks[f"block_{color}"])
            obs += list(pos) + list(self.p.getEulerFromQuaternion(orn))
        return np.asarray(obs, dtype=np.float64)

    def random_scene_obs(self, rng: np.random.Generator) -> np.ndarray:
        """CALVIN's reset without scene_obs: joints at 0, lights off, blocks on random surfaces, not touching."""
        obs = np.zeros(24)
        surfaces = ("table", "slider_left", "slider_right")
        for _ in range(1000):
            for k, color in enumerate(BLOCKS):
                surface = surfaces[rng.integers(3)]
                x = rng.uniform(*self.cfg.spawn_x[surface])
                y = rng.uniform(*SPAWN_Y[surface])
                z = BLOCK_Z if surface == "table" else SLIDER_BLOCK_Z
                obs[6 + 6 * k: 12 + 6 * k] = (x, y, z, 0, 0, rng.uniform(-np.pi, np.pi))
            self.reset(obs)
            if not self._blocks_touch():
                return obs
        raise RuntimeError("could not place the blocks without contact in 1000 tries")

    def _blocks_touch(self) -> bool:
        uids = list(self.blocks.values())
        return any(self.p.getClosestPoints(a, b, 0.002) for i, a in enumerate(uids) for b in uids[i + 1:])

    def info(self) -> dict:
        """CALVIN's scene_info: what the task oracles read."""
        q = self.articulation()
        movable = {}
        for name, uid in self.blocks.items():
            pos, orn = self.p.getBasePositionAndOrientation(uid)
            lin, ang = self.p.getBaseVelocity(uid)
            movable[name] = {
                "uid": uid, "current_pos": np.array(pos), "current_orn": np.array(orn),
                "current_lin_vel": np.array(lin), "current_ang_vel": np.array(ang), "contacts": contacts(self.p, uid),
            }
        return {
            "fixed_objects": {"table": {"uid": self.uid, "links": dict(self.links)}},
            "movable_objects": movable,
            "doors": {n: {"current_state": q[n]} for n in ("base__slide", "base__drawer")},
            "buttons": {"base__button": {"joint_state": q["base__button"]}},
            "switches": {"base__switch": {"joint_state": q["base__switch"]}},
            "lights": {name: {"logical_state": state} for name, state in self.lights.items()},
        }


def contacts(bullet, uid: int) -> set[tuple[int, int]]:
    """Contacts of body ``uid`` reduced to (other body uid, other link index), as CALVIN's oracles read them."""
    return {(c[2], c[4]) for c in bullet.getContactPoints(bodyA=uid)}
