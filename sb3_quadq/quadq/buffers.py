"""A Dict replay buffer that keeps the observations as one flat array, so that a batch is one tensor, not one per key."""

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize


class FlatDictObs(dict):
    """
    A Dict observation batch whose values are column views of one (batch, features) tensor, ``flat``.

    ``flat`` is what ``CombinedExtractor`` would compute from the dict (each key flattened, concatenated in the order
    of the observation space), so a network can read it instead of extracting the features again.
    """

    flat: th.Tensor

    @classmethod
    def from_flat(cls, flat: th.Tensor, shapes: dict[str, tuple[int, ...]]) -> "FlatDictObs":
        """:param flat: shape (batch, sum of the keys' sizes), the keys' columns in the order of ``shapes``"""
        obs = cls()
        for key, (columns, shape) in column_layout(shapes).items():
            obs[key] = flat[:, columns].view(-1, *shape)
        obs.flat = flat
        return obs


def column_layout(shapes: dict[str, tuple[int, ...]]) -> dict[str, tuple[slice, tuple[int, ...]]]:
    """Each key's columns in the flat array (keys side by side in the order of ``shapes``) and its shape."""
    layout, start = {}, 0
    for key, shape in shapes.items():
        size = math.prod(shape)
        layout[key] = (slice(start, start + size), shape)
        start += size
    return layout


def flattens_to_one_array(observation_space: spaces.Space) -> bool:
    """Whether a Dict observation can be stored flat: every key a float32 Box that is not an image."""
    return isinstance(observation_space, spaces.Dict) and all(
        isinstance(space, spaces.Box) and space.dtype == np.float32 and not is_image_space(space)
        for space in observation_space.spaces.values()
    )


class FlatDictReplayBuffer(DictReplayBuffer):
    """
    ``DictReplayBuffer`` with all keys stored side by side in one float32 array per time step.

    ``observations[key]`` are views of that array, so ``add`` and everything else of ``DictReplayBuffer`` work as
    before; a sample indexes the flat array once and returns :class:`FlatDictObs` batches (the same values as
    ``DictReplayBuffer``'s, from the same random draws). With ``VecNormalize`` it samples as ``DictReplayBuffer``.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space, a Dict of float32 Boxes
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as for ``DictReplayBuffer``)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
    ):
        if not flattens_to_one_array(observation_space):
            raise ValueError(
                f"FlatDictReplayBuffer needs a Dict observation space of float32 Boxes (no images), got {observation_space}"
            )
        super().__init__(buffer_size, observation_space, action_space, device, n_envs, optimize_memory_usage,
                         handle_timeout_termination)  # fmt: skip
        n_features = sum(math.prod(shape) for shape in self.obs_shape.values())
        self.flat_observations = np.zeros((self.buffer_size, self.n_envs, n_features), dtype=np.float32)
        self.flat_next_observations = np.zeros_like(self.flat_observations)
        self.observations = self._key_views(self.flat_observations)
        self.next_observations = self._key_views(self.flat_next_observations)

    def _key_views(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        views = {}
        for key, (columns, shape) in column_layout(self.obs_shape).items():
            views[key] = flat[:, :, columns].reshape(self.buffer_size, self.n_envs, *shape)
            assert np.shares_memory(views[key], flat)
        return views

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Pickling copies the key views apart from the flat arrays: make them views again.
        self.__dict__.update(state)
        self.observations = self._key_views(self.flat_observations)
        self.next_observations = self._key_views(self.flat_next_observations)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        del state["observations"], state["next_observations"]
        return state

    def _get_samples(  # type: ignore[override]
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
    ) -> DictReplayBufferSamples:
        if env is not None:
            return super()._get_samples(batch_inds, env)
        # The same draw as DictReplayBuffer's, so that a seeded run samples the same transitions.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        return DictReplayBufferSamples(
            observations=FlatDictObs.from_flat(self.to_torch(self.flat_observations[batch_inds, env_indices]), self.obs_shape),
            actions=self.to_torch(self.actions[batch_inds, env_indices]),
            next_observations=FlatDictObs.from_flat(
                self.to_torch(self.flat_next_observations[batch_inds, env_indices]), self.obs_shape
            ),
            dones=self.to_torch(self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(
                -1, 1
            ),
            rewards=self.to_torch(self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env)),
        )
