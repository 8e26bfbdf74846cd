"""What both driving tasks share: validated config, the step loop, reward bookkeeping and the ``info`` contract.

Per step, ``info`` holds ``reward_terms`` (``safety``, ``comfort``, ``efficiency``, ``terminal``; they sum to the
reward) and flat floats for plotting (``ego_x``, ``ego_lateral``, ``ego_speed``, ``ego_long_acc``,
``ego_yaw_rate``, ``command``). On the step an episode ends it also holds ``is_success``, ``crashed``,
``termination_reason``, ``commanded`` (whether the task's decision module asked for the manoeuvre in this episode;
evaluation reports success over those episodes separately) and the metrics of
:data:`sb3_quadq.envs.metrics.METRIC_KEYS`.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import logger as gym_logger
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.graphics import EnvViewer

from sb3_quadq.envs.config import BASE_SCHEMA, TRAFFIC_SCHEMA, Key, check_cross_keys, merge_config
from sb3_quadq.envs.metrics import EpisodeMetrics
from sb3_quadq.envs.observation import TaskObservation
from sb3_quadq.envs.traffic import KMH, TrafficSpawner


class DrivingTaskEnv(AbstractEnv):
    """Base class of :class:`~sb3_quadq.envs.lane_change.LaneChangeEnv` and :class:`~sb3_quadq.envs.ramp_merge.RampMergeEnv`.

    Subclasses define ``FEATURES``, ``CONTROL_ERROR_CHANNELS``, ``TASK_SCHEMA``, ``JERK_AXIS`` and the hooks
    ``_make_action_type``, ``_reset``, ``_update_task``, ``_reward_terms``, ``_termination``,
    ``observation_vector``, ``control_error``, ``_command`` and ``_record_gaps``, and may override
    ``_was_commanded`` (default ``True``).

    :param config: config overrides (validated, see ``default_config``)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    FEATURES: tuple = ()
    CONTROL_ERROR_CHANNELS: tuple = ()
    TASK_SCHEMA: ClassVar[dict[str, Key]] = {}
    JERK_AXIS = "longitudinal"
    metadata: ClassVar[dict] = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, config: dict | None = None, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"Invalid render_mode {render_mode!r}; allowed: None or one of {self.metadata['render_modes']}")
        self._episode_over = False
        self.spawner: TrafficSpawner | None = None
        self.metrics: EpisodeMetrics | None = None
        self.start_lateral_y = 0.0
        self._last = {"speed": 0.0, "heading": 0.0, "long_acc": 0.0, "yaw_rate": 0.0}
        self._last_terms = {"safety": 0.0, "comfort": 0.0, "efficiency": 0.0, "terminal": 0.0}
        super().__init__(config=config, render_mode=render_mode)

    # ----------------------------------------------------------------------------------------------- config
    @classmethod
    def default_config(cls) -> dict:
        return {
            "simulation_frequency": 10,  # [Hz]; one simulation frame per agent step
            "policy_frequency": 10,  # [Hz]
            "screen_width": 800,
            "screen_height": 200,
            "centering_position": [0.3, 0.5],
            "scaling": 4.0,
            "show_trajectories": False,
            "render_agent": True,
            "offscreen_rendering": None,
            "manual_control": False,
            "real_time_rendering": False,
            "neighbour_vehicles_connected_lanes": True,  # FastRoad always searches along lane lines
            "departure_interval": [5.0, 10.0],  # [s] per lane (paper §5.1)
            "initial_speed_kmh": [30.0, 50.0],  # [km/h] (paper §5.1)
            "desired_speed_kmh": [80.0, 120.0],  # [km/h] IDM desired speed / speed limit (paper §5.1)
            "driver_shares": {"aggressive": 0.1, "defensive": 0.1},
            "duration": 40.0,  # [s] time limit (truncation)
        }

    @classmethod
    def config_schema(cls) -> dict[str, Key]:
        """Every allowed config key with its type and range."""
        return {**BASE_SCHEMA, **TRAFFIC_SCHEMA, "duration": Key("float", 1.0, 3600.0), **cls.TASK_SCHEMA}

    def configure(self, config: dict | None) -> None:
        """Validate and merge ``config`` (nested dicts key by key).

        :param config: keys to change
        :raises ValueError: on an unknown key, a wrong type or an out-of-range value, naming the key
        """
        merged = merge_config(self.config, config, self.config_schema())
        check_cross_keys(merged)
        self._check_task_config(merged)
        self.config = merged
        super().configure(None)

    def _check_task_config(self, config: dict) -> None:
        """Constraints between task keys (subclasses)."""

    # ------------------------------------------------------------------------------------------------ spaces
    def define_spaces(self) -> None:
        self.observation_type = TaskObservation(self)
        self.action_type = self._make_action_type()
        self.observation_space = self.observation_type.space()
        self.action_space = self.action_type.space()

    def _make_action_type(self):
        raise NotImplementedError

    @property
    def dt(self) -> float:
        """Agent step interval Δt [s]."""
        return 1.0 / self.config["policy_frequency"]

    def _make_spawner(self, entry_lanes: list, exit_x: float, progress=None) -> TrafficSpawner:
        return TrafficSpawner(
            entry_lanes=entry_lanes,
            exit_x=exit_x,
            progress=progress,
            departure_interval=tuple(self.config["departure_interval"]),
            initial_speed=tuple(v * KMH for v in self.config["initial_speed_kmh"]),
            desired_speed=tuple(v * KMH for v in self.config["desired_speed_kmh"]),
            shares=dict(self.config["driver_shares"]),
        )

    def _start_episode(self) -> None:
        """Reset the per-episode bookkeeping once the scene exists (called at the end of ``_reset``)."""
        self._episode_over = False
        self.metrics = EpisodeMetrics(dt=self.dt, jerk_axis=self.JERK_AXIS)
        self._last = {"speed": self.vehicle.speed, "heading": self.vehicle.heading, "long_acc": 0.0, "yaw_rate": 0.0}
        self._last_terms = {"safety": 0.0, "comfort": 0.0, "efficiency": 0.0, "terminal": 0.0}

    # -------------------------------------------------------------------------------------------------- step
    def step(self, action: np.ndarray) -> tuple[dict, float, bool, bool, dict]:
        """Apply the physical action for one agent step (NaN raises, out-of-range is clipped).

        :param action: the action, in the units of ``action_space``
        :return: observation, reward, terminated, truncated, info
        """
        if self.road is None or self.vehicle is None:
            raise RuntimeError("Call reset() before step()")
        if self._episode_over:  # as gymnasium's own envs: warn, the simulation goes on
            gym_logger.warn("step() called after this episode ended (terminated or truncated); call reset() first")
        self.action_type.act(action)  # validates (raises on NaN) before anything moves
        self.time += self.dt
        self._simulate(action)
        self.spawner.step(self.road, self.np_random, self.time)
        self._measure_ego()
        self._update_task()
        obs = self.observation_type.observe()
        terminated, truncated, reason = self._termination()
        terms = self._reward_terms()
        terms["terminal"] = self._terminal_penalty(reason) if (terminated or truncated) else 0.0
        self._last_terms = terms
        reward = float(sum(terms.values()))
        info = self._info(obs, action)
        if terminated or truncated:
            info.update(self._episode_end_info(reason))
            self._episode_over = True
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, truncated, info

    def _measure_ego(self) -> None:
        ego = self.vehicle
        long_acc = (ego.speed - self._last["speed"]) / self.dt
        yaw_rate = float(np.arctan2(np.sin(ego.heading - self._last["heading"]), np.cos(ego.heading - self._last["heading"])))
        yaw_rate /= self.dt
        self._last = {"speed": ego.speed, "heading": ego.heading, "long_acc": long_acc, "yaw_rate": yaw_rate}
        self.metrics.record(long_acc, ego.speed * yaw_rate, yaw_rate)
        self._record_gaps()

    def _terminal_penalty(self, reason: str) -> float:
        key = f"{reason}_penalty"
        return float(self.config[key]) if key in self.config else 0.0

    # -------------------------------------------------------------------------------------------------- info
    def _info(self, obs: dict, action: np.ndarray | None = None) -> dict:
        ego = self.vehicle
        x, y = self._road_position(ego)
        return {
            "reward_terms": dict(self._last_terms),
            "ego_x": float(x),
            "ego_lateral": float(-(y - self.start_lateral_y)),  # highway-env's y grows to the right
            "ego_speed": float(ego.speed),
            "ego_long_acc": float(self._last["long_acc"]),
            "ego_yaw_rate": float(self._last["yaw_rate"]),
            "command": float(self._command()),
        }

    def _episode_end_info(self, reason: str) -> dict:
        return {
            "is_success": reason == "success",
            "crashed": bool(self.vehicle.crashed),
            "termination_reason": reason,
            "commanded": bool(self._was_commanded()),
            **self.metrics.summary(),
        }

    def _was_commanded(self) -> bool:
        """Whether the decision module asked for the manoeuvre in this episode (default: always, e.g. the merge).

        Episodes without a command (lane change: no feasible side in time, so the ego keeps its lane) are successes
        for a do-nothing policy; evaluation reports the success rate over the commanded episodes next to the overall one.
        """
        return True

    def render(self) -> np.ndarray | None:
        """Render; ``rgb_array`` draws offscreen, so it also works headless (``SDL_VIDEODRIVER=dummy``)."""
        if self.viewer is None and self.render_mode == "rgb_array":
            self.viewer = EnvViewer(self)
            # highway-env's viewer turns drawing off under the dummy video driver; offscreen drawing needs no display.
            self.viewer.enabled = True
        return super().render()

    # highway-env hooks, answered from the same state as ``step``.
    def _reward(self, action: np.ndarray) -> float:
        return float(sum(self._last_terms.values()))

    def _rewards(self, action: np.ndarray) -> dict[str, float]:
        return dict(self._last_terms)

    def _is_terminated(self) -> bool:
        return self._termination()[0]

    def _is_truncated(self) -> bool:
        return self._termination()[1]

    # ------------------------------------------------------------------------------------------------- hooks
    def _update_task(self) -> None:
        raise NotImplementedError

    def _reward_terms(self) -> dict[str, float]:
        raise NotImplementedError

    def _termination(self) -> tuple[bool, bool, str]:
        raise NotImplementedError

    def observation_vector(self) -> np.ndarray:
        raise NotImplementedError

    def control_error(self) -> tuple[np.ndarray, np.ndarray]:
        raise NotImplementedError

    def _command(self) -> float:
        raise NotImplementedError

    def _record_gaps(self) -> None:
        raise NotImplementedError

    def _road_position(self, vehicle) -> tuple[float, float]:
        """(distance along the road, lateral position, right positive) [m]: world x, y unless the road curves."""
        return vehicle.position[0], vehicle.position[1]

    def bumper_gap(self, front, rear) -> float:
        """Bumper-to-bumper distance along the road from ``rear`` to ``front`` [m]."""
        return self._road_position(front)[0] - self._road_position(rear)[0] - (front.LENGTH + rear.LENGTH) / 2

    def _record_pair_gap(self, front, rear) -> None:
        """Record the bumper gap and closing speed between ``front`` and ``rear`` (one of them the ego)."""
        self.metrics.record_gap(self.bumper_gap(front, rear), getattr(rear, "speed", 0.0) - getattr(front, "speed", 0.0))
