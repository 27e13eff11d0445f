"""One trial of the interaction scene in MuJoCo: the robot's gesture, the person's head, sensors.

The scene (``model.xml``, shipped beside this module) holds a table, six cubes on an arc around
the person's neck axis, a small humanoid robot (0.58 m, about NAO's size) standing on the table
and a seated person. A trial lasts ``trial_duration`` simulated seconds:

* **Gesture.** The robot's right arm (shoulder yaw, shoulder pitch, elbow, wrist; position servos)
  moves from its resting pose to point straight at the chosen cube, holds, and returns to rest
  during the last ``gesture_return`` seconds. The reference is a minimum-jerk profile; the
  parameter theta in [param_min, param_max] sets the gesture's intensity through its duration:
  ``u = (theta - param_min) / (param_max - param_min)``,
  ``T_move = gesture_slow + u (gesture_fast - gesture_slow)``, so the arm's peak speed
  ``1.875 A / T_move`` (A the joint-space amplitude) grows linearly with ``1 / T_move``. Only the
  arm collides (with the robot's body and the table), so any contact is a self-collision.
* **Head.** The person's neck (yaw and pitch hinges, a 4.5 kg head) is driven by position servos
  (natural frequency 30 rad/s, damping ratio 0.89) toward a sequence of ``n`` gaze targets,
  one per window of ``trial_duration / n`` seconds. Each gaze shift follows a minimum-jerk
  reference whose duration ``max(head_min_shift, 1.875 |shift| / head_peak_speed)`` caps its peak
  angular speed at ``head_peak_speed`` (300 deg/s by default, a human head's peak speed in large
  gaze shifts), so the measured yaw lags the target and is smoothed by the head's inertia.
  Targets are clipped to the neck's range (+-86 deg). With ``ideal_head`` the head is placed on
  each target at once (no lag, no clipping): the scene's observations then have the abstract
  channel's distribution.
* **Sensors.** At the end of each window the ``head_yaw`` sensor (a joint-position sensor on the
  neck's yaw hinge, the heading of the face) is read: ``n`` yaw samples per trial, in degrees.
  With ``tracker='camera'`` the yaw is read from the image of the robot's face-tracking camera
  instead (:meth:`ScenePhysics.camera_yaw`: where the nose sits on the head's silhouette,
  through a lookup table calibrated once at known yaws).

The person's engagement, the gaze targets and the tracker are in :class:`Interaction`: the
targets are drawn from the project's head-pose model (``engagerl.headpose``; docs/model.md,
"Head-pose channel"): ``yaw_j = cube_yaw + s z_j`` with ``s = hp_k |theta - mu*|`` when the
robot points at the expected cube and ``s = hp_k hp_wrong_spread`` (looking elsewhere) when
not; the tracker adds ``sigma_n z'_j`` and feeds the samples, relative to the pointed cube's yaw,
to :class:`engagerl.headpose.estimator.EngagementEstimator`, whose estimate gives the reward as the
abstract channel does. The engagement itself follows the task's dynamics (docs/model.md, "Task").
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from engagerl.errors import UsageError
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.task import TaskConfig, engagement_step, reengagement, reward, reward_split

if TYPE_CHECKING:
    import mujoco

MODEL_XML = Path(__file__).with_name("model.xml")
"""The scene's MuJoCo model, shipped in the package."""
N_CUBES = 6
CUBE_NAMES = tuple(f"cube{i}" for i in range(1, N_CUBES + 1))
ARM_JOINTS = ("shoulder_yaw", "shoulder_pitch", "elbow", "wrist")
HEAD_JOINTS = ("neck_yaw", "neck_pitch")
CAMERAS = ("overview", "robot_head", "robot_tracker")
REST_POSE = (0.0, 1.45, -0.35, 0.0)
"""The arm's resting pose (radians): hanging beside the torso, the forearm slightly forward."""
CUBE_HALF = 0.03
TABLE_Z = 0.72
TRACKERS = ("sensor", "camera")
CAMERA_TRACKER_SIZE = (200, 150)
"""Width, height of the ``robot_tracker`` camera's image that the camera tracker reads."""
FACE_GEOMS = ("p_head", "p_hair", "p_nose", "p_eye_l", "p_eye_r", "p_pupil_l", "p_pupil_r")
TIMESTEP = 0.005
"""The physics time step of model.xml (s)."""


@dataclass(frozen=True)
class SceneSettings:
    """The physical scene's settings, by name (``engagerl scene --scene k=v``, ``gym.make``)."""

    trial_duration: float = 1.2
    """simulated seconds per trial (fixed)"""
    control_dt: float = 0.01
    """seconds between updates of the servos' references (a multiple of the 5 ms time step)"""
    ideal_head: bool = False
    """place the head on each gaze target at once (no lag): the abstract channel's statistics"""
    head_peak_speed: float = 300.0
    """largest angular speed of a gaze shift's reference (deg/s)"""
    head_min_shift: float = 0.12
    """shortest duration of a gaze shift (s), however small"""
    gesture_slow: float = 0.8
    """duration (s) of the pointing movement at theta = param_min (the gentlest gesture)"""
    gesture_fast: float = 0.25
    """duration (s) of the pointing movement at theta = param_max (the most intense)"""
    gesture_return: float = 0.3
    """seconds at the end of the trial in which the arm returns to rest"""
    cube_radius: float = 0.6
    """distance (m) of the cubes from the person's neck axis"""
    cube_yaws: tuple[float, ...] = (-50.0, -30.0, -10.0, 10.0, 30.0, 50.0)
    """yaw (deg) of cubes 1..6 as seen from the person (0: looking at the robot)"""
    tracker: str = "sensor"
    """where the yaw is read: 'sensor' (the head_yaw joint sensor) or 'camera' (the robot's head
    camera image; needs rendering, a few trials per second)"""

    def __post_init__(self) -> None:
        for name in ("trial_duration", "control_dt", "head_peak_speed", "head_min_shift",
                     "gesture_slow", "gesture_fast", "gesture_return", "cube_radius"):
            x = getattr(self, name)
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
                raise UsageError(f"scene setting {name}={x!r} must be a positive number")
        steps = self.control_dt / TIMESTEP
        if abs(steps - round(steps)) > 1e-9:
            raise UsageError(f"scene setting control_dt={self.control_dt} must be a multiple "
                             f"of the {TIMESTEP} s physics time step")
        if self.gesture_slow + self.gesture_return > self.trial_duration + 1e-12 or \
                self.gesture_fast + self.gesture_return > self.trial_duration + 1e-12:
            raise UsageError("the gesture (gesture_slow or gesture_fast, plus gesture_return) "
                             f"must fit in trial_duration={self.trial_duration} s")
        if len(self.cube_yaws) != N_CUBES or not all(
                math.isfinite(y) and abs(y) <= 80.0 for y in self.cube_yaws):
            raise UsageError(f"scene setting cube_yaws needs {N_CUBES} yaws within +-80 degrees")
        if self.tracker not in TRACKERS:
            raise UsageError(f"scene setting tracker={self.tracker!r}; valid: "
                             f"{', '.join(TRACKERS)}")
        if self.trial_duration / self.control_dt < 1:
            raise UsageError("trial_duration must hold at least one control step")

    def with_overrides(self, overrides: dict[str, str]) -> SceneSettings:
        """A copy with settings given as strings (from ``--scene k=v,...``)."""
        kinds = {f.name: getattr(self, f.name) for f in fields(self)}
        new: dict[str, Any] = {}
        for key, text in overrides.items():
            if key not in kinds:
                raise UsageError(f"unknown scene setting {key!r}; valid: "
                                 f"{', '.join(scene_setting_names())}")
            current = kinds[key]
            try:
                if isinstance(current, bool):
                    if text.lower() not in ("true", "false", "1", "0", "yes", "no"):
                        raise ValueError
                    new[key] = text.lower() in ("true", "1", "yes")
                elif isinstance(current, tuple):
                    new[key] = tuple(float(x) for x in text.split("/"))
                elif isinstance(current, str):
                    new[key] = text
                else:
                    new[key] = float(text)
            except ValueError:
                raise UsageError(f"scene setting {key}={text!r} is malformed (expected "
                                 f"{type(current).__name__})") from None
        return replace(self, **new)


def scene_setting_names() -> list[str]:
    return [f.name for f in fields(SceneSettings)]


def min_jerk(s: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk profile 10 s^3 - 15 s^4 + 6 s^5 on s in [0, 1] (Flash & Hogan 1985)."""
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def _min_jerk1(s: float) -> float:
    s = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s))


def gesture_intensity(theta: float, param_min: float, param_max: float) -> float:
    """u in [0, 1]: where theta lies in [param_min, param_max] (clipped)."""
    return min(1.0, max(0.0, (theta - param_min) / (param_max - param_min)))


class ScenePhysics:
    """The MuJoCo model and data of the scene, and one trial of gesture and head motion."""

    def __init__(self, settings: SceneSettings | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.settings = settings or SceneSettings()
        self.model = mujoco.MjModel.from_xml_path(str(MODEL_XML))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._arm_q = np.array([m.joint(j).qposadr[0] for j in ARM_JOINTS])
        self._arm_u = np.array([m.actuator(j).id for j in ARM_JOINTS])
        self._yaw_q = int(m.joint("neck_yaw").qposadr[0])
        self._yaw_v = int(m.joint("neck_yaw").dofadr[0])
        self._pitch_q = int(m.joint("neck_pitch").qposadr[0])
        self._pitch_v = int(m.joint("neck_pitch").dofadr[0])
        self._yaw_u = int(m.actuator("neck_yaw").id)
        self._pitch_u = int(m.actuator("neck_pitch").id)
        lo, hi = m.actuator("neck_yaw").ctrlrange
        self.yaw_range = (float(lo), float(hi))
        self._yaw_sensor = int(m.sensor_adr[m.sensor("head_yaw").id])
        self.n_sub = int(round(self.settings.control_dt / m.opt.timestep))
        self.control_steps = int(round(self.settings.trial_duration / self.settings.control_dt))
        self._place_cubes()
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self.reset()

    # -- geometry ---------------------------------------------------------------------------
    @property
    def neck_axis(self) -> np.ndarray:
        """World (x, y) of the person's neck yaw axis."""
        return self.model.body("person").pos[:2].copy()

    def head_centre(self) -> np.ndarray:
        return self.data.body("p_head").xpos.copy()

    def _place_cubes(self) -> None:
        s = self.settings
        cx, cy = self.neck_axis
        for name, yaw in zip(CUBE_NAMES, s.cube_yaws, strict=True):
            psi = math.radians(yaw)
            # the person faces -x; positive yaw turns the face towards -y
            self.model.body(name).pos[:] = (cx - s.cube_radius * math.cos(psi),
                                            cy - s.cube_radius * math.sin(psi),
                                            TABLE_Z + CUBE_HALF)

    def cube_position(self, cube: int) -> np.ndarray:
        """World position of cube ``cube`` (0-based)."""
        return self.model.body(CUBE_NAMES[cube]).pos.copy()

    def pointing_pose(self, cube: int) -> np.ndarray:
        """Arm joint angles that point the straight arm from the shoulder at the cube's centre."""
        shoulder = self.data.body("r_shoulder").xpos
        d = self.cube_position(cube) - shoulder
        yaw = math.atan2(d[1], d[0])
        pitch = math.atan2(-d[2], math.hypot(d[0], d[1]))  # positive: pointing down
        return np.array([yaw, pitch, 0.0, 0.0])

    def head_pitch_to(self, cube: int) -> float:
        """Neck pitch (rad, positive down) that looks at the cube from the head's centre."""
        d = self.cube_position(cube) - self.head_centre()
        return math.atan2(-d[2], math.hypot(d[0], d[1]))

    # -- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """The initial pose: arm at rest, the person looking at the robot."""
        mj, m, d = self._mj, self.model, self.data
        mj.mj_resetData(m, d)
        d.qpos[self._arm_q] = REST_POSE
        d.ctrl[self._arm_u] = REST_POSE
        mj.mj_forward(m, d)
        self._yaw_ref = 0.0
        self.contacts = 0

    def head_yaw(self) -> float:
        """The ``head_yaw`` sensor (degrees) at the current state."""
        return math.degrees(float(self.data.sensordata[self._yaw_sensor]))

    # -- the camera tracker -------------------------------------------------------------------
    def face_ratio(self) -> float:
        """Where the nose sits on the head in the robot camera's image, in head heights.

        The horizontal offset of the nose's pixels from the middle of the head's silhouette
        (head, hair and face), divided by the silhouette's height; NaN when the nose is hidden.
        """
        seg = self.segment("robot_tracker", *CAMERA_TRACKER_SIZE)
        if not hasattr(self, "_face_ids"):
            self._face_ids = np.array([self.model.geom(g).id for g in FACE_GEOMS])
            self._nose_id = int(self.model.geom("p_nose").id)
        head = np.isin(seg, self._face_ids)
        nose = np.nonzero(seg == self._nose_id)[1]
        if nose.size == 0 or not head.any():
            return math.nan
        rows, cols = np.nonzero(head)
        height = rows.max() - rows.min() + 1
        return float((nose.mean() - 0.5 * (cols.min() + cols.max())) / height)

    def _calibrate_camera(self) -> None:
        """Face ratio at known yaws (-60..60 degrees, the pointed cubes' pitch): a lookup table.

        Done once, as a tracker is calibrated once for a seated person; the state is restored.
        """
        m, d = self.model, self.data
        saved = (d.qpos.copy(), d.qvel.copy(), d.time)
        pitch = self.head_pitch_to(0)  # every cube is at the same distance: the same pitch
        yaws = np.arange(-60.0, 60.5, 2.5)
        ratios = []
        for yaw in yaws:
            d.qpos[self._yaw_q] = math.radians(yaw)
            d.qpos[self._pitch_q] = pitch
            self._mj.mj_forward(m, d)
            ratios.append(self.face_ratio())
        d.qpos[:], d.qvel[:], d.time = saved
        self._mj.mj_forward(m, d)
        r = np.asarray(ratios)
        if not (np.all(np.isfinite(r)) and np.all(np.diff(r) > 0)):
            raise RuntimeError("the camera tracker's calibration is not monotonic")
        self._cal = (r, yaws)
        self._last_camera_yaw = 0.0

    def camera_yaw(self) -> float:
        """The head's yaw (deg) read from the robot camera's image (the calibrated face ratio).

        Outside the calibrated range the reading saturates at +-60 degrees; when the nose is
        hidden it holds its last value, as a tracker that loses the face does.
        """
        if not hasattr(self, "_cal"):
            self._calibrate_camera()
        ratio = self.face_ratio()
        if math.isfinite(ratio):
            self._last_camera_yaw = float(np.interp(ratio, *self._cal))
        return self._last_camera_yaw

    def arm_trajectory(self, cube: int, theta_u: float) -> np.ndarray:
        """The arm's reference (control_steps x 4) for one trial: out, hold, back to rest."""
        s = self.settings
        t = (np.arange(self.control_steps) + 1) * s.control_dt
        t_move = s.gesture_slow + theta_u * (s.gesture_fast - s.gesture_slow)
        t_back = s.trial_duration - s.gesture_return
        rest = np.asarray(REST_POSE)
        point = self.pointing_pose(cube)
        out = np.asarray(min_jerk(t / t_move))[:, None]
        back = np.asarray(min_jerk((t - t_back) / s.gesture_return))[:, None]
        return rest + (point - rest) * out * (1.0 - back)

    def run_trial(self, cube: int, theta_u: float, gaze_yaws: np.ndarray,
                  on_frame: Callable[[int], None] | None = None,
                  frame_every: int = 0) -> np.ndarray:
        """Simulate one trial; return the ``head_yaw`` sensor (deg) at the end of each window.

        ``cube``: 0-based; ``theta_u``: the gesture's intensity in [0, 1]; ``gaze_yaws``: one
        gaze target (deg) per window. ``on_frame(k)`` is called every ``frame_every`` control
        steps (for video).
        """
        mj, m, d, s = self._mj, self.model, self.data, self.settings
        n = int(gaze_yaws.size)
        K = self.control_steps
        bounds = [int(round(j * K / n)) for j in range(n + 1)]
        pitch = self.head_pitch_to(cube)
        # Every servo reference of the trial is known before it starts (the references do not
        # depend on the state), so they are laid out first, one row of d.ctrl per control step.
        ctrl = np.empty((K, m.nu))
        ctrl[:] = d.ctrl
        ctrl[:, self._pitch_u] = pitch
        ctrl[:, self._arm_u] = self.arm_trajectory(cube, theta_u)
        ctrl[:, self._yaw_u] = self._yaw_references(gaze_yaws, bounds)
        out = np.empty(n)
        ideal = s.ideal_head
        camera = s.tracker != "sensor"
        n_sub = self.n_sub
        yaw_q, yaw_v, pitch_q, pitch_v = self._yaw_q, self._yaw_v, self._pitch_q, self._pitch_v
        frames = on_frame is not None and frame_every > 0
        dctrl, qpos, qvel = d.ctrl, d.qpos, d.qvel
        step = mj.mj_step
        contacts = 0
        for j in range(n):
            k0, k1 = bounds[j], bounds[j + 1]
            if ideal and k1 > k0:  # the head is placed on target j at once
                qpos[yaw_q] = math.radians(float(gaze_yaws[j]))
                qvel[yaw_v] = 0.0
                qpos[pitch_q] = pitch
                qvel[pitch_v] = 0.0
            for k in range(k0, k1):
                dctrl[:] = ctrl[k]
                step(m, d, nstep=n_sub)
                contacts += d.ncon
                if frames and (k + 1) % frame_every == 0:
                    on_frame(k + 1)  # type: ignore[misc]
            # end of window j: read the sensor
            if ideal:
                qpos[yaw_q] = math.radians(float(gaze_yaws[j]))
                qvel[yaw_v] = 0.0
            mj.mj_forward(m, d)
            out[j] = self.camera_yaw() if camera else self.head_yaw()
        self.contacts += int(contacts)
        return out

    def _yaw_references(self, gaze_yaws: np.ndarray, bounds: list[int]) -> np.ndarray:
        """The neck yaw servo's reference (rad) at each control step of a trial.

        Window j shifts from where the reference stood towards target j (clipped to the neck's
        range) along a minimum-jerk profile of duration ``max(head_min_shift, 1.875 |shift| /
        head_peak_speed)``; the ideal head's reference is the target itself.
        """
        s = self.settings
        lo, hi = self.yaw_range
        dt = s.control_dt
        speed = math.radians(s.head_peak_speed)
        refs = np.empty(bounds[-1])
        for j in range(len(bounds) - 1):
            k0, k1 = bounds[j], bounds[j + 1]
            if k1 == k0:
                continue
            goal = min(hi, max(lo, math.radians(float(gaze_yaws[j]))))
            if s.ideal_head:
                refs[k0:k1] = goal
            else:
                start = self._yaw_ref
                dur = max(s.head_min_shift, 1.875 * abs(goal - start) / speed)
                prof = min_jerk(np.arange(1, k1 - k0 + 1) * dt / dur)
                refs[k0:k1] = start + (goal - start) * prof
            self._yaw_ref = float(refs[k1 - 1])
        return refs

    # -- rendering --------------------------------------------------------------------------
    def render(self, camera: str = "overview", width: int = 320, height: int = 240
               ) -> np.ndarray:
        """An RGB frame (height x width x 3, uint8) from a named camera of the scene."""
        if camera not in CAMERAS:
            raise UsageError(f"unknown camera {camera!r}; valid: {', '.join(CAMERAS)}")
        r = self._renderer(width, height)
        r.update_scene(self.data, camera=camera)
        return np.asarray(r.render()).copy()

    def segment(self, camera: str = "overview", width: int = 320, height: int = 240
                ) -> np.ndarray:
        """Per-pixel geom id (-1: background) from a named camera."""
        r = self._renderer(width, height)
        r.enable_segmentation_rendering()
        try:
            r.update_scene(self.data, camera=camera)
            seg = np.asarray(r.render())[..., 0].copy()
        finally:
            r.disable_segmentation_rendering()
        return seg

    def _renderer(self, width: int, height: int) -> mujoco.Renderer:
        key = (width, height)
        if key not in self._renderers:
            m = self.model
            if width > m.vis.global_.offwidth or height > m.vis.global_.offheight:
                raise UsageError(f"frame {width}x{height} exceeds the scene's offscreen buffer "
                                 f"({m.vis.global_.offwidth}x{m.vis.global_.offheight})")
            try:
                self._renderers[key] = self._mj.Renderer(m, height, width)
            except Exception as exc:  # no OpenGL context: say how to get one, in one line
                gl = os.environ.get("MUJOCO_GL", "(unset)")
                raise UsageError(
                    f"cannot render the scene with MUJOCO_GL={gl} ({type(exc).__name__}: "
                    f"{str(exc).splitlines()[0] if str(exc) else 'no detail'}); headless "
                    "rendering needs Mesa's EGL (Debian: libegl-mesa0, MUJOCO_GL=egl) or "
                    "OSMesa (libosmesa6, MUJOCO_GL=osmesa)") from None
        return self._renderers[key]

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    def __deepcopy__(self, memo: dict[int, Any]) -> ScenePhysics:
        # The model is shared (never changed after construction); the data is copied. Renderers
        # hold GL contexts and are not copied.
        import copy

        new = object.__new__(ScenePhysics)
        for k, v in self.__dict__.items():
            if k in ("model", "_mj", "settings"):
                new.__dict__[k] = v
            elif k == "data":
                new.__dict__[k] = copy.copy(v)
            elif k == "_renderers":
                new.__dict__[k] = {}
            else:
                new.__dict__[k] = copy.deepcopy(v, memo)
        return new


@dataclass
class TrialRecord:
    """What one trial produced (actions 1-based, angles in degrees)."""

    trial: int
    action: int
    param: float
    a_star: int
    mu_star: float
    engagement: float
    e_hat: float
    reward: float
    msd: float
    h_hat: float
    gaze: np.ndarray = field(repr=False)
    """the gaze targets (deg)"""
    yaw: np.ndarray = field(repr=False)
    """what the tracker reported (deg): the sensor plus measurement noise"""


def scene_task(task: TaskConfig, settings: SceneSettings) -> TaskConfig:
    """The task with the scene's cube yaws (the tracker knows where the cubes are)."""
    if task.n_actions > N_CUBES:
        raise UsageError(f"the scene has {N_CUBES} cubes; n_actions={task.n_actions} is too many")
    if task.reward_source != "headpose":
        task = replace(task, reward_source="headpose")
    return replace(task, cube_yaws=tuple(settings.cube_yaws[: max(task.n_actions, 1)]))


class Interaction:
    """The person and the head-pose tracker in the scene: one trial at a time.

    Construction stores the configuration; :meth:`reset` starts a session with the person's own
    random stream (gaze targets and tracker noise; the agent has its own). Trial t (1-based) uses
    the task's optimal action and mu* of step t.
    """

    def __init__(self, task: TaskConfig | None = None, settings: SceneSettings | None = None,
                 *, seed: int = 0) -> None:
        self.settings = settings or SceneSettings()
        self.task = scene_task(task or TaskConfig(reward_source="headpose"), self.settings)
        self.physics = ScenePhysics(self.settings)
        if self.task.hp_n_obs > self.physics.control_steps:
            raise UsageError(f"hp_n_obs={self.task.hp_n_obs} head-pose readings do not fit in "
                             f"the trial's {self.physics.control_steps} control steps; lower "
                             "hp_n_obs or raise trial_duration")
        self._a_star, self._mu_star = self.task.schedule_arrays()
        self.reset(seed)

    @property
    def steps(self) -> int:
        return int(self._a_star.size)

    def reset(self, seed: int) -> None:
        self.rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(seed), 1])))
        self.estimator = EngagementEstimator.from_task(self.task)
        self.engagement = self.task.e0
        self.t = 0
        self.physics.reset()

    def set_schedule(self, task: TaskConfig) -> None:
        """Continue under another schedule of (a*, mu*); the trials already played must agree.

        Everything but the schedule must be the same task (the person and the estimator).
        """
        new = scene_task(task, self.settings)
        if replace(new, a_star=None, mu_star=None) != replace(self.task, a_star=None,
                                                                mu_star=None):
            raise UsageError("set_schedule may change only the schedule of the task")
        a, mu = new.schedule_arrays()
        t = self.t
        if not (np.array_equal(a[:t], self._a_star[:t]) and
                np.array_equal(mu[:t], self._mu_star[:t])):
            raise UsageError(f"the new schedule differs in the {t} trials already played")
        self.task = new
        self._a_star, self._mu_star = a, mu

    def optimum(self, t: int | None = None) -> tuple[int, float]:
        """(optimal action 1-based, mu*) of trial t (default: the next one)."""
        k = min(self.t if t is None else t - 1, self.steps - 1)
        return int(self._a_star[k]) + 1, float(self._mu_star[k])

    def trial(self, action: int, theta: float, on_frame: Callable[[int], None] | None = None,
              frame_every: int = 0) -> TrialRecord:
        """Execute decision (action 1-based, theta); return what the trial produced."""
        task = self.task
        if not 1 <= action <= task.n_actions:
            raise UsageError(f"action {action} must lie in 1..{task.n_actions}")
        theta = min(max(float(theta), task.param_min), task.param_max)
        a_opt, mu_opt = self.optimum()
        optimal = action == a_opt
        # the person's engagement: the task's dynamics (docs/model.md, "Task")
        h = reengagement(theta, mu_opt, task.width)
        e_prev = self.engagement
        self.engagement = float(engagement_step(self.engagement, optimal, h, task.eta1,
                                                task.eta2, task.e_min, task.e_max))
        # gaze targets: the head-pose model's spread around the pointed cube
        spread = task.hp_k * (abs(theta - mu_opt) if optimal else task.hp_wrong_spread)
        cube_yaw = float(task.cube_yaws[action - 1])
        n = task.hp_n_obs
        gaze = cube_yaw + spread * self.rng.standard_normal(n)
        noise = task.sigma_n * self.rng.standard_normal(n)
        u = gesture_intensity(theta, task.param_min, task.param_max)
        sensed = self.physics.run_trial(action - 1, u, gaze, on_frame, frame_every)
        yaw = sensed + noise
        # the tracker -> estimator -> reward, as the abstract channel
        est = self.estimator
        previous = est.e_hat
        e_hat = est.update(yaw, target_yaw=cube_yaw)
        if task.hp_reward_delta == "true":  # the change term from the real engagement
            r = float(reward_split(e_hat, self.engagement - e_prev, task.lam, task.e_min,
                                   task.e_max))
        else:
            r = float(reward(e_hat, previous, task.lam, task.e_min, task.e_max))
        self.t += 1
        return TrialRecord(self.t, action, theta, a_opt, mu_opt, self.engagement, e_hat, r,
                           est.msd, est.h_hat, gaze, yaw)
