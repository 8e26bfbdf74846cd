"""Mirror augmentation of replayed transitions: each sampled transition is replaced by its mirror image with p = 1/2.

On a task that is its own left/right mirror image (``sb3_quadq.envs.mirror``), (M s, M a, r, M s') is a transition of
the task too, so every change to one side also trains the other side's states and actions, at the same batch size
(and with a few tensor operations more per gradient step).
"""

from __future__ import annotations

import numpy as np
import torch as th
from stable_baselines3.common.type_aliases import DictReplayBufferSamples

from sb3_quadq.envs.mirror import Mirror
from sb3_quadq.quadq.buffers import FlatDictObs, column_layout

MIRROR_PROBABILITY = 0.5


class BatchMirror:
    """
    A :class:`~sb3_quadq.envs.mirror.Mirror` applied to flat Dict batches (:class:`~sb3_quadq.quadq.buffers.FlatDictObs`).

    :param mirror: the env's mirror
    :param obs_shapes: the replay buffer's ``obs_shape`` (its keys in the order of the flat columns)
    :param device: PyTorch device of the batches
    """

    def __init__(self, mirror: Mirror, obs_shapes: dict[str, tuple[int, ...]], device: th.device) -> None:
        if set(mirror.sources) != set(obs_shapes):
            raise ValueError(f"The env's mirror covers the keys {sorted(mirror.sources)}, the observations have "
                             f"{sorted(obs_shapes)}")  # fmt: skip
        sources, signs = [], []
        for key, (columns, _) in column_layout(obs_shapes).items():
            if len(mirror.sources[key]) != columns.stop - columns.start:
                raise ValueError(f"The env's mirror of {key!r} has {len(mirror.sources[key])} entries, the observation "
                                 f"{columns.stop - columns.start}")  # fmt: skip
            sources.append(columns.start + mirror.sources[key])
            signs.append(mirror.signs[key])
        self.obs_shapes = obs_shapes
        self.sources = th.as_tensor(np.concatenate(sources), device=device)
        self.signs = th.as_tensor(np.concatenate(signs), dtype=th.float32, device=device)
        self.action_signs = th.as_tensor(mirror.action_signs, dtype=th.float32, device=device)

    def observations(self, obs: FlatDictObs) -> FlatDictObs:
        return FlatDictObs.from_flat(obs.flat[:, self.sources] * self.signs, self.obs_shapes)

    def __call__(self, samples: DictReplayBufferSamples) -> DictReplayBufferSamples:
        """The batch with each transition replaced by its mirror image with probability 1/2 (torch's generator)."""
        flip = th.rand(len(samples.actions), 1, device=self.signs.device) < MIRROR_PROBABILITY

        def obs(batch: FlatDictObs) -> FlatDictObs:
            return FlatDictObs.from_flat(th.where(flip, self.observations(batch).flat, batch.flat), self.obs_shapes)

        return samples._replace(
            observations=obs(samples.observations),
            actions=th.where(flip, samples.actions * self.action_signs, samples.actions),
            next_observations=obs(samples.next_observations),
        )
