"""What both driving tasks share: validated config, highway-env's step protocol and the ``info`` contract.

The step is highway-env's own ``AbstractEnv.step``: advance the clock, ``_simulate(action)``, observe,
``_reward(action)``, ``_is_terminated()``, ``_is_truncated()``, ``_info(obs, action)``. The envs fill in those hooks
instead of a step of their own, so a highway-env user finds the reward terms where highway-env keeps them
(``_rewards`` and ``info["rewards"]``) and any highway-env tool that calls the hooks gets the step's values.
``_simulate`` does the step's work once: it validates the action (a NaN raises before anything moves), runs
highway-env's simulation frames, departs and removes traffic, measures the ego, updates the task's state and settles
the step's outcome, the termination (terminated, truncated, reason) and the reward terms; the hooks after it only
read that outcome, so nothing is computed twice.

Per step, ``info`` holds highway-env's ``speed``, ``crashed``, ``action`` and ``rewards`` (``safety``,
``comfort``, ``efficiency``, ``terminal``; they sum to the reward) and the flat floats of
:data:`sb3_quadq.envs.metrics.TRACE_KEYS` for plotting (``ego_x``, ``ego_lateral``, ``ego_speed``,
``ego_long_acc``, ``ego_yaw_rate``, ``command``). On the step an episode ends it also holds ``is_success``,
``termination_reason``, ``commanded`` (whether the task's decision module asked for the manoeuvre in this episode;
evaluation reports success over those episodes separately) and the metrics of
:data:`sb3_quadq.envs.metrics.METRIC_KEYS`. ``reset`` returns the same per-step keys, with zero rewards.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import logger as gym_logger
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.envs.common.graphics import EnvViewer

from sb3_quadq.envs.config import BASE_SCHEMA, TRAFFIC_SCHEMA, Key, check_cross_keys, merge_config, schema_defaults
from sb3_quadq.envs.metrics import EpisodeMetrics
from sb3_quadq.envs.observation import TaskObservation
from sb3_quadq.envs.traffic import KMH, TrafficSpawner
from sb3_quadq.envs.vehicles import validate_action

_NO_TERMS = {"safety": 0.0, "comfort": 0.0, "efficiency": 0.0, "terminal": 0.0}
_NOT_ENDED = (False, False, "")


class DrivingTaskEnv(AbstractEnv):
    """Base class of :class:`~sb3_quadq.envs.lane_change.LaneChangeEnv` and :class:`~sb3_quadq.envs.ramp_merge.RampMergeEnv`.

    Subclasses define ``TASK``, ``FEATURES``, ``CONTROL_ERROR_CHANNELS``, ``TASK_SCHEMA``, ``JERK_AXIS`` and the
    hooks ``_make_action_type``, ``_reset``, ``_update_task``, ``_reward_terms``, ``_termination``,
    ``observation_vector``, ``control_error``, ``_command`` and ``_record_gaps``, and may override
    ``_was_commanded`` (default ``True``); a preset of a task sets ``DEFAULT_OVERRIDES``.

    :param config: config overrides (validated, see ``default_config``)
    :param render_mode: ``None``, ``"human"`` or ``"rgb_array"``
    """

    #: The task, ``"lane_change"`` or ``"ramp_merge"`` (the same for a preset): tooling picks its per-task plots by it.
    TASK: ClassVar[str] = ""
    FEATURES: tuple = ()
    CONTROL_ERROR_CHANNELS: tuple = ()
    TASK_SCHEMA: ClassVar[dict[str, Key]] = {}
    #: A preset's own defaults of the task's keys (e.g. ``RampMerge-v0``); the schema's defaults are the task's.
    DEFAULT_OVERRIDES: ClassVar[dict] = {}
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
        self._last_terms = dict(_NO_TERMS)
        self._last_termination = _NOT_ENDED
        self._step_start_time = 0.0
        super().__init__(config=config, render_mode=render_mode)

    # ----------------------------------------------------------------------------------------------- config
    @classmethod
    def default_config(cls) -> dict:
        """Every key's default, from :meth:`config_schema`, with a preset's ``DEFAULT_OVERRIDES`` (validated)."""
        schema = cls.config_schema()
        return merge_config(schema_defaults(schema), cls.DEFAULT_OVERRIDES, schema)

    @classmethod
    def config_schema(cls) -> dict[str, Key]:
        """Every allowed config key with its type, range and default."""
        duration = Key("float", 1.0, 3600.0, default=40.0)  # [s] time limit (truncation)
        return {**BASE_SCHEMA, **TRAFFIC_SCHEMA, "duration": duration, **cls.TASK_SCHEMA}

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
        self._last_terms = dict(_NO_TERMS)
        self._last_termination = _NOT_ENDED
        self._step_start_time = self.time

    # -------------------------------------------------------------------------------------------------- step
    def _simulate(self, action: np.ndarray | None = None) -> None:
        """The step's work, called by highway-env's ``step`` once the clock is advanced (module docstring).

        :param action: the physical action, in the units of ``action_space`` (NaN raises ``ValueError``,
            out-of-range is clipped)
        """
        if self._episode_over:  # as gymnasium's own envs: warn, the simulation goes on
            gym_logger.warn("step() called after this episode ended (terminated or truncated); call reset() first")
        try:
            # The check act() makes, before the first frame moves anything; act() itself runs in that frame.
            validate_action(action, self.action_type.low, self.action_type.high)
        except ValueError:
            self.time = self._step_start_time  # highway-env's step advanced the clock; a refused action moves nothing
            raise
        super()._simulate(action)
        self.spawner.step(self.road, self.np_random, self.time)
        self._measure_ego()
        self._update_task()
        self._last_termination = self._termination()
        terminated, truncated, reason = self._last_termination
        terms = self._reward_terms()
        terms["terminal"] = self._terminal_penalty(reason) if (terminated or truncated) else 0.0
        self._last_terms = terms
        self._episode_over = self._episode_over or terminated or truncated
        self._step_start_time = self.time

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

    # ------------------------------------------------------------------------------------ highway-env's hooks
    def _rewards(self, action: np.ndarray | None = None) -> dict[str, float]:
        """The step's reward terms (Table 1's ``safety``, ``comfort``, ``efficiency``, and ``terminal``), weighted.

        :param action: unused: the terms are those ``_simulate`` settled for the step's (clipped) action
        """
        return dict(self._last_terms)

    def _reward(self, action: np.ndarray | None = None) -> float:
        """The step reward, the sum of :meth:`_rewards` (the weights are inside the terms)."""
        return float(sum(self._rewards(action).values()))

    def _is_terminated(self) -> bool:
        return self._last_termination[0]

    def _is_truncated(self) -> bool:
        return self._last_termination[1]

    def _info(self, obs: dict, action: np.ndarray | None = None) -> dict:
        """highway-env's ``speed``, ``crashed``, ``action`` and ``rewards``, the trace keys, and the episode-end keys."""
        info = super()._info(obs, action)
        ego = self.vehicle
        x, y = self._road_position(ego)
        info.update(
            {
                "ego_x": float(x),
                "ego_lateral": float(-(y - self.start_lateral_y)),  # highway-env's y grows to the right
                "ego_speed": float(ego.speed),
                "ego_long_acc": float(self._last["long_acc"]),
                "ego_yaw_rate": float(self._last["yaw_rate"]),
                "command": float(self._command()),
            }
        )
        terminated, truncated, reason = self._last_termination
        if terminated or truncated:
            info.update(self._episode_end_info(reason))
        return info

    def _episode_end_info(self, reason: str) -> dict:
        return {
            "is_success": reason == "success",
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

    # ------------------------------------------------------------------------------------------------- hooks
    def _update_task(self) -> None:
        raise NotImplementedError

    def _reward_terms(self) -> dict[str, float]:
        """Table 1's weighted ``safety``, ``comfort`` and ``efficiency`` of the state after the step (``rewards.py``)."""
        raise NotImplementedError

    def _termination(self) -> tuple[bool, bool, str]:
        """(terminated, truncated, reason) of the state after the step; reason ``""`` while the episode goes on."""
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
