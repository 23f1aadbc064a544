"""Gymnasium env for a registered task: robosuite 1.5 + MuJoCo, Panda, OSC_POSE at 20 Hz.

`TaskScene` is the robosuite env (a ManipulationEnv on a TableArena) built from a task
spec; `TaskEnv` wraps it with our observations, subtask tracking, the disturbance,
the scripted expert and rendering.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede the mujoco import

import copy

import gymnasium as gym
import mujoco
import numpy as np
from robosuite.controllers import load_composite_controller_config
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.tasks import ManipulationTask

from moedp.sim.disturbance import NO_DISTURBANCE_INFO, Disturbance
from moedp.sim.task import SubtaskTracker, Task
from moedp.sim.world import World, quat_wxyz_to_xyzw

OBSERVATION_MODES = ("lowdim", "image")
CAMERAS = ("agentview", "robot0_eye_in_hand")
CONTROL_FREQ = 20
TABLE_SIZE = (0.8, 0.8, 0.05)
TABLE_OFFSET = (0.0, 0.0, 0.8)


def default_controller() -> dict:
    """robosuite's BASIC composite controller for the Panda: arm OSC_POSE (delta), gripper GRIP.

    The Panda's own default file is the BASIC config restricted to the parts it has
    (the generic BASIC file also configures torso, head, legs and a left arm).
    """
    config = load_composite_controller_config(controller=None, robot="Panda")
    assert config["type"] == "BASIC" and config["body_parts"]["right"]["type"] == "OSC_POSE", config
    return config


class TaskScene(ManipulationEnv):
    """The robosuite env of one task: table, Panda, the task's movables and fixtures."""

    def __init__(self, task: Task, controller: dict, seed: int | None):
        self.task = task
        self.table_offset = np.array(TABLE_OFFSET)
        self.movable_specs = task.movables()
        self.fixture_specs = task.fixtures()
        super().__init__(
            robots="Panda",
            controller_configs=controller,
            gripper_types="default",
            use_camera_obs=False,  # we render ourselves, only when asked
            has_renderer=False,
            has_offscreen_renderer=False,
            renderer="mujoco",  # robosuite's default creates an (unused) viewer object
            control_freq=CONTROL_FREQ,
            horizon=task.horizon,
            ignore_done=True,  # TaskEnv handles termination and truncation
            hard_reset=False,  # rebuilding the model every reset costs ~1 s
            seed=seed,
        )

    def _load_model(self):
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_SIZE, table_offset=TABLE_OFFSET)
        arena.set_origin([0, 0, 0])
        self.movables = {m.name: m.build(m.name) for m in self.movable_specs}
        self.fixtures = {}
        for spec in self.fixture_specs:
            obj = spec.build(spec.name)
            body = obj.get_obj()
            x, y, z = spec.pos
            body.set("pos", f"{x} {y} {z + TABLE_OFFSET[2]}")
            body.set("quat", f"{np.cos(spec.yaw / 2)} 0 0 {np.sin(spec.yaw / 2)}")
            self.fixtures[spec.name] = obj
        self.model = ManipulationTask(
            mujoco_arena=arena,
            mujoco_robots=[robot],
            mujoco_objects=[*self.fixtures.values(), *self.movables.values()],
        )

    def _reset_internal(self):
        super()._reset_internal()
        if not hasattr(self, "world"):  # ids stay valid: the model is never rebuilt (hard_reset=False)
            self.world = World(self, self.movables, self.fixtures)
        for name, (pos, quat) in self.sample_placements().items():
            self.world.set_pose(name, pos, quat)
        self.task.arrange(self.world, self.rng)

    def sample_placements(self, tries: int = 2000) -> dict:
        """Uniform placement per movable, rejecting overlaps with earlier objects and fixtures."""
        fixtures: list[tuple[np.ndarray, float]] = [
            (self.world.pos(name)[:2], obj.horizontal_radius) for name, obj in self.fixtures.items()
        ]
        movables: list[tuple[np.ndarray, float]] = []
        poses = {}
        for spec in self.movable_specs:
            if spec.placement is None:  # the task's arrange() places it
                continue
            obj = self.movables[spec.name]
            radius = obj.horizontal_radius
            p = spec.placement
            if p.on is None:
                origin, surface, placed = self.table_offset[:2], self.table_offset[2], fixtures + movables
            else:  # on top of a fixture (e.g. a pot on the stove)
                if p.on not in self.fixtures:
                    raise ValueError(
                        f"{self.task.name}: {spec.name} is placed on "
                        f"{p.on!r}, which is not a fixture of the task"
                    )
                origin = self.world.pos(p.on)[:2]
                surface = self.world.pos(p.on)[2] + self.fixtures[p.on].top_offset[2]
                placed = movables
            for _ in range(tries):
                xy = np.array([self.rng.uniform(*p.x), self.rng.uniform(*p.y)]) + origin
                # keep room for the open fingers (~3 cm) between objects
                if all(np.linalg.norm(xy - c) > radius + r + 0.03 for c, r in placed):
                    break
            else:
                raise RuntimeError(f"{self.task.name}: could not place {spec.name} without overlap")
            yaw = self.rng.uniform(*p.yaw)
            z = surface - obj.bottom_offset[2] + 0.001
            poses[spec.name] = (np.array([*xy, z]), np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
            movables.append((xy, radius))
        return poses

    def reward(self, action=None):
        return 0.0

    def _check_success(self):
        return False


ROBOT_VISUAL_GROUP, ROBOT_HULL_GROUP = 4, 3
ROBOT_HULL_RGBA = (0.82, 0.82, 0.84, 1.0)


def robot_render_options(model: mujoco.MjModel) -> dict[bool, mujoco.MjvOption]:
    """Render options keyed by ``cheap``.

    The Panda's visual meshes (~170k triangles with its pedestal) cost ~30 ms per frame
    on a CPU rasteriser whatever the image size. Observation cameras (cheap) draw the
    robot with its collision hulls instead (~15k triangles, recoloured grey): ~7 ms per
    84x84 frame. `render()` (videos, PNGs) draws the full visual meshes. Objects and
    fixtures look the same in both. Geom groups only affect drawing, not physics.
    """
    robot_prefixes = ("robot0_", "gripper0_", "fixed_mount0_")
    for g in range(model.ngeom):
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) or ""
        if not body.startswith(robot_prefixes):
            continue
        if model.geom_group[g] == 1:  # robosuite: 1 = visual, 0 = collision
            model.geom_group[g] = ROBOT_VISUAL_GROUP
        elif model.geom_group[g] == 0:
            model.geom_group[g] = ROBOT_HULL_GROUP
            model.geom_rgba[g] = ROBOT_HULL_RGBA
    options = {}
    for cheap in (True, False):
        option = mujoco.MjvOption()
        option.geomgroup[:] = 0
        option.geomgroup[1] = 1  # objects, table, fixtures (visual geoms)
        option.geomgroup[ROBOT_HULL_GROUP if cheap else ROBOT_VISUAL_GROUP] = 1
        options[cheap] = option
    return options


class TaskEnv(gym.Env):
    """Gymnasium API over `TaskScene`; see docs/sim-contract.md for the surface."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": CONTROL_FREQ}

    def __init__(
        self,
        task: Task,
        observations: str = "lowdim",
        disturbance: str | None = None,
        seed: int | None = None,
        *,
        disturbance_delay: int = 5,
        image_size: int = 84,
        controller: dict | None = None,
        task_failure: bool = True,
    ):
        if observations not in OBSERVATION_MODES:
            raise ValueError(f"observations={observations!r}: expected one of {OBSERVATION_MODES}")
        if disturbance is not None and disturbance not in task.disturbance_objects:
            raise ValueError(
                f"disturbance={disturbance!r} is not a disturbable object of task {task.name!r}; "
                f"expected None or one of {task.disturbance_objects}"
            )
        self.task = task
        self.observations = observations
        self.image_size = int(image_size)
        self.controller = copy.deepcopy(controller) if controller is not None else default_controller()
        self.scene = TaskScene(task, self.controller, seed)
        for name in list(self.scene.observation_names):  # we read state directly; skip robosuite's sensors
            self.scene.modify_observable(name, "enabled", False)
        self.world = self.scene.world
        self.tracker = SubtaskTracker(task, check_failure=bool(task_failure))
        self.disturbance = Disturbance(disturbance, delay=disturbance_delay) if disturbance else None
        self._step = 0
        self._renderers: dict[int, mujoco.Renderer] = {}
        self._render_options = robot_render_options(self.world.model)

        # Like robosuite's object-state: absolute pose plus the object's offset from the gripper
        # (world frame): the quantity a reaching policy needs, given directly instead of
        # leaving a small CPU-trained network to learn the subtraction.
        self.object_layout = [
            x
            for n in self.world.movable_names
            for x in ((f"{n}_pos", 3), (f"{n}_quat", 4), (f"{n}_to_robot0_eef_pos", 3))
        ]
        self.object_layout += [(j, 1) for j in self.world.fixture_joints]
        object_dim = sum(size for _, size in self.object_layout)
        spaces = {
            "robot0_eef_pos": gym.spaces.Box(-np.inf, np.inf, (3,), np.float64),
            "robot0_eef_quat": gym.spaces.Box(-1, 1, (4,), np.float64),
            "robot0_gripper_qpos": gym.spaces.Box(-np.inf, np.inf, (2,), np.float64),
            "object": gym.spaces.Box(-np.inf, np.inf, (object_dim,), np.float64),
        }
        if observations == "image":
            for cam in CAMERAS:
                spaces[f"{cam}_image"] = gym.spaces.Box(
                    0, 255, (self.image_size, self.image_size, 3), np.uint8
                )
        self.observation_space = gym.spaces.Dict(spaces)
        low, high = self.scene.action_spec
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
        self._reset_episode()

    # --- gymnasium API -----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.scene.rng = np.random.default_rng(seed)  # robot init noise and placements
        self.scene.reset()
        self.world = self.scene.world
        self._reset_episode()
        return self._observation(), self._info()

    def step(self, action, images: bool = True):
        """Gymnasium's step. images=False leaves the camera frames out of this step's observation:
        on an image env they are most of a step's cost, and a caller that keeps only some steps'
        observations (a policy reads the last n_obs_steps of each chunk) need not render the rest."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (7,):
            raise ValueError(f"action must have shape (7,) (xyz, axis-angle, gripper); got {action.shape}")
        self.scene.step(action)
        # robosuite ends on mj_step, whose positions are from before the last integration:
        # recompute kinematics so obs, predicates and get_state() describe the same instant
        self.scene.sim.forward()
        self._step += 1
        if self.disturbance is not None:
            self.disturbance.step(self.world, self._step)
        self.tracker.update(self.world)
        info = self._info()
        terminated = info["success"] or self.tracker.has_failed
        truncated = not terminated and self._step >= self.task.horizon
        return self._observation(images), float(info["success"]), terminated, truncated, info

    def observe(self) -> dict:
        """The observation of the current state (e.g. after `set_state`)."""
        return self._observation()

    def close(self):
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        self.scene.close()

    # --- contract extras ---------------------------------------------------------
    def make_expert(self, seed: int | None = None):
        return self.task.make_expert(self.world, seed, self.controller_output_max)

    def get_state(self) -> np.ndarray:
        return self.scene.sim.get_state().flatten()

    def set_state(self, state) -> None:
        """Restore a MuJoCo state (time, qpos, qvel); episode bookkeeping is not rewound."""
        self.scene.sim.set_state_from_flattened(np.asarray(state))
        self.scene.sim.forward()

    @property
    def env_args(self) -> dict:
        return {
            "task": self.task.name,
            "observations": self.observations,
            "disturbance": self.disturbance.object_name if self.disturbance else None,
            "disturbance_delay": self.disturbance.delay if self.disturbance else 5,
            "image_size": self.image_size,
            "controller": copy.deepcopy(self.controller),
            "task_failure": self.tracker.check_failure,
        }

    @property
    def controller_output_max(self) -> list[float]:
        return list(self.controller["body_parts"]["right"]["output_max"])

    def workspace_ranges(self) -> dict[str, dict[str, np.ndarray]]:
        """Rough min/max of each low-dim key and the action, for a policy that has seen no data.

        `DiffusionPolicy.fit_normalizer` takes it as it takes a dataset's stats: benchmarks and
        tests run untrained policies in the real env with it (positions: the table's box;
        offsets from the gripper: +-0.5 m; quaternions and fixture joints: +-1).
        """
        table_lo, table_hi = np.array([-0.5, -0.5, 0.8]), np.array([0.5, 0.5, 1.2])
        bounds = []
        for label, size in self.object_layout:
            if label.endswith("_to_robot0_eef_pos"):
                bounds.append((-0.5 * np.ones(3), 0.5 * np.ones(3)))
            elif label.endswith("_pos"):
                bounds.append((table_lo, table_hi))
            else:
                bounds.append((-np.ones(size), np.ones(size)))
        lo, hi = zip(*bounds)
        return {
            "robot0_eef_pos": {"min": table_lo, "max": table_hi + [0, 0, 0.1]},
            "robot0_eef_quat": {"min": -np.ones(4), "max": np.ones(4)},
            "robot0_gripper_qpos": {"min": -0.05 * np.ones(2), "max": 0.05 * np.ones(2)},
            "object": {"min": np.concatenate(lo), "max": np.concatenate(hi)},
            "action": {
                "min": self.action_space.low.astype(np.float64),
                "max": self.action_space.high.astype(np.float64),
            },
        }

    @property
    def step_count(self) -> int:
        return self._step

    def render(self, camera: str = "agentview", size: int = 256, reflections: bool = True) -> np.ndarray:
        """An upright RGB frame (uint8, size x size x 3), multisampled. reflections=False skips the
        table's mirror pass: ~1.8x faster on a CPU renderer (evaluation videos use it)."""
        self._renderer(size, cheap=False).scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflections
        return self._render(camera, size, cheap=False)

    # --- internals ---------------------------------------------------------------
    def _reset_episode(self) -> None:
        self._step = 0
        if self.disturbance is not None:
            self.disturbance.reset(self.world)
        self.tracker.reset(self.world)

    def _renderer(self, size: int, cheap: bool) -> mujoco.Renderer:
        key = (size, cheap)
        if key not in self._renderers:
            model = self.world.model
            # multisampling is fixed when the GL context is made; off for observations
            model.vis.quality.offsamples = 0 if cheap else 4
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, size)
            model.vis.global_.offheight = max(model.vis.global_.offheight, size)
            try:
                renderer = mujoco.Renderer(model, size, size)
            except mujoco.FatalError as error:
                raise RuntimeError(
                    f"could not create an offscreen renderer ({error}); with no display, set "
                    "MUJOCO_GL=egl before anything imports mujoco (importing moedp.sim first does it)"
                ) from error
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = not cheap
            self._renderers[key] = renderer
        return self._renderers[key]

    def _render(self, camera: str, size: int, cheap: bool) -> np.ndarray:
        renderer = self._renderer(size, cheap)
        renderer.update_scene(self.world.data, camera=camera, scene_option=self._render_options[cheap])
        return renderer.render()  # mujoco.Renderer already returns rows top-first (upright)

    def _observation(self, images: bool = True) -> dict:
        w = self.world
        parts = []
        eef = w.eef_pos
        for name in w.movable_names:
            pos = w.pos(name)
            parts.extend((pos, quat_wxyz_to_xyzw(w.quat(name)), pos - eef))
        parts.extend(np.array([w.joint_qpos(j)]) for j in w.fixture_joints)
        obs = {
            "robot0_eef_pos": eef,
            "robot0_eef_quat": w.eef_body_quat_xyzw,
            "robot0_gripper_qpos": w.gripper_qpos,
            "object": np.concatenate(parts) if parts else np.zeros(0),
        }
        if images and self.observations == "image":
            for cam in CAMERAS:
                obs[f"{cam}_image"] = self._render(cam, self.image_size, cheap=True)
        return obs

    def _info(self) -> dict:
        info = self.tracker.info(self.world)
        info["grasped_object"] = self.world.grasped_object()
        info["disturbance"] = self.disturbance.info() if self.disturbance else dict(NO_DISTURBANCE_INFO)
        return info
