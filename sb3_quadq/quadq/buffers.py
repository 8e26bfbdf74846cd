"""Dict replay buffers that keep the observations as one flat array, so that a batch is one tensor, not one per key."""

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, NStepReplayBuffer
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import DictReplayBufferSamples, ReplayBufferSamples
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
        sizes = [math.prod(shape) for shape in shapes.values()]
        # One split for every key (a view each); a key of one dimension needs no reshape: 25 us less a batch.
        for (key, shape), columns in zip(shapes.items(), th.split(flat, sizes, dim=1), strict=True):
            obs[key] = columns if len(shape) == 1 else columns.view(-1, *shape)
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
        # The same draw as DictReplayBuffer's, so that a seeded run samples the same transitions (with one env the
        # draw is all zeros and takes nothing from numpy's generator: skipped). Indexing copies the arrays already:
        # to_torch(copy=False) shares that memory on the CPU instead of copying it once more (together 40 us less).
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),)) if self.n_envs > 1 else 0
        rows = batch_inds, env_indices
        dones = self.dones[rows] * (1 - self.timeouts[rows])
        rewards = self._normalize_reward(self.rewards[rows].reshape(-1, 1), env)
        observations = self.to_torch(self.flat_observations[rows], copy=False)
        next_observations = self.to_torch(self.flat_next_observations[rows], copy=False)
        return DictReplayBufferSamples(
            observations=FlatDictObs.from_flat(observations, self.obs_shape),
            actions=self.to_torch(self.actions[rows], copy=False),
            next_observations=FlatDictObs.from_flat(next_observations, self.obs_shape),
            dones=self.to_torch(dones.reshape(-1, 1), copy=False),
            rewards=self.to_torch(rewards, copy=False),
        )


class FlatDictNStepReplayBuffer(FlatDictReplayBuffer, NStepReplayBuffer):
    """
    :class:`FlatDictReplayBuffer` sampling n-step returns: SB3's ``NStepReplayBuffer`` for Dict observations.

    Sampling runs ``NStepReplayBuffer._get_samples`` itself on the flat arrays, so a batch holds exactly what SB3
    computes on a Box observation (and from the same random draws):

    - ``rewards``: R = Σ_{k=0}^{K-1} γ^k r_{t+k}, with K ≤ n ending at the first done or timeout of the window;
    - ``discounts``: γ^K, the discount of the bootstrap term, so that the TD target is R + γ^K (1 − done) V(s_{t+K});
    - ``next_observations``: s_{t+K}, the next observation of the window's last step;
    - ``dones``: done of that step, 0 when it was a timeout (the episode did not end; with
      ``handle_timeout_termination``), as SB3 does. The newest stored step counts as a timeout while sampling, so
      that no window runs on into the oldest transitions once the buffer has wrapped around.

    Observations come back as :class:`FlatDictObs`; with ``VecNormalize`` each key is normalised as
    ``DictReplayBuffer`` normalises it.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space, a Dict of float32 Boxes
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Not supported (as for ``DictReplayBuffer`` and ``NStepReplayBuffer``)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit)
        separately and treat the task as infinite horizon task.
    :param n_steps: Number of steps to accumulate rewards for n-step returns
    :param gamma: Discount factor for future rewards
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
        n_steps: int = 3,
        gamma: float = 0.99,
    ):
        # The storage is FlatDictReplayBuffer's (DictReplayBuffer's __init__ skips ReplayBuffer's and therefore
        # NStepReplayBuffer's): set what NStepReplayBuffer.__init__ would set.
        super().__init__(buffer_size, observation_space, action_space, device, n_envs, optimize_memory_usage,
                         handle_timeout_termination)  # fmt: skip
        self.n_steps = n_steps
        self.gamma = gamma

    def _get_samples(  # type: ignore[override]
        self,
        batch_inds: np.ndarray,
        env: VecNormalize | None = None,
    ) -> DictReplayBufferSamples:
        # SB3's n-step sampling indexes ``observations[inds, env_inds]`` as one array: hand it the flat arrays.
        key_views = self.observations, self.next_observations
        self.observations, self.next_observations = self.flat_observations, self.flat_next_observations
        try:
            samples: ReplayBufferSamples = NStepReplayBuffer._get_samples(self, batch_inds, env)
        finally:
            self.observations, self.next_observations = key_views
        return DictReplayBufferSamples(
            observations=FlatDictObs.from_flat(samples.observations, self.obs_shape),  # type: ignore[arg-type]
            actions=samples.actions,
            next_observations=FlatDictObs.from_flat(samples.next_observations, self.obs_shape),  # type: ignore[arg-type]
            dones=samples.dones,
            rewards=samples.rewards,
            discounts=samples.discounts,
        )

    def _normalize_obs(  # type: ignore[override]
        self,
        obs: np.ndarray | dict[str, np.ndarray],
        env: VecNormalize | None = None,
    ) -> np.ndarray | dict[str, np.ndarray]:
        """A flat batch normalised key by key (``VecNormalize`` keeps statistics per key), flat again after."""
        if env is None or not isinstance(obs, np.ndarray):
            return super()._normalize_obs(obs, env)
        layout = column_layout(self.obs_shape)
        keys = {key: obs[:, columns].reshape(-1, *shape) for key, (columns, shape) in layout.items()}
        normalized = env.normalize_obs(keys)
        return np.concatenate([np.asarray(normalized[key]).reshape(len(obs), -1) for key in layout], axis=1, dtype=np.float32)
