import contextlib
import io
import math
import pathlib
import warnings
from collections.abc import Iterator
from numbers import Real
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import ActionNoise, NormalActionNoise, VectorizedActionNoise
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import (
    GymEnv,
    MaybeCallback,
    PyTorchObs,
    ReplayBufferSamples,
    Schedule,
    TrainFrequencyUnit,
)
from stable_baselines3.common.utils import LinearSchedule, get_parameters_by_name, polyak_update
from torch.nn import functional as F
from torch.optim import optimizer as torch_optimizer

from sb3_quadq.quadq.buffers import FlatDictNStepReplayBuffer, FlatDictReplayBuffer, flattens_to_one_array
from sb3_quadq.quadq.mirror import BatchMirror
from sb3_quadq.quadq.policies import (
    CnnPolicy,
    MlpPolicy,
    MultiInputPolicy,
    QuadQPolicy,
    QuadraticQNetwork,
    UnsupportedActionSpaceError,
)

SelfQuadQ = TypeVar("SelfQuadQ", bound="QuadQ")

LOSSES = ("mse", "huber")
# "auto" pre-training: the paper's schedule, at most this fraction of the first learn() call's gradient steps.
PAPER_PRETRAIN_STEPS = 1_000
AUTO_PRETRAIN_FRACTION = 0.1


# The smallest positive float32, a denormal: multiplying it by 1 gives 0 exactly when denormals are flushed.
_SMALLEST_DENORMAL = th.tensor([1], dtype=th.int32).view(th.float32)


@contextlib.contextmanager
def flush_denormals() -> Iterator[None]:
    """
    Flush denormal floats to zero in this thread (``torch.set_flush_denormal``), restoring the previous mode after.

    Adam's first moments of weights whose gradient has become zero decay through the denormal range, where the CPU
    computes far slower: with it the fused Adam step on RampMerge-v1 took 0.19 ms instead of 0.44 ms. Values below
    1.2e-38 become 0, which changes no weight of these networks (an update of that size is below their float32 ulp).
    """
    was_on = (_SMALLEST_DENORMAL * 1.0).item() == 0.0
    if was_on or not th.set_flush_denormal(True):  # already on, or a CPU without the mode
        yield
        return
    try:
        yield
    finally:
        th.set_flush_denormal(False)


def fused_adam_step(optimizer: th.optim.Optimizer) -> bool:
    """
    One step of a fused ``Adam``, calling its kernel as ``Adam.step`` does, without the per-step bookkeeping around it.

    That bookkeeping (hooks, grouping the tensors by device) cost 0.1 ms a step, more than the kernel for these
    networks. Applies to a plain ``Adam(fused=True)`` with one parameter group, its state created by a first
    ``step()`` and no hooks; returns ``False`` (nothing done) otherwise, and the caller steps the optimizer itself.
    """
    if type(optimizer) is not th.optim.Adam or len(optimizer.param_groups) != 1:
        return False
    group = optimizer.param_groups[0]
    if not group["fused"] or group["amsgrad"] or group["maximize"] or group["capturable"] or group["differentiable"]:
        return False
    if optimizer._optimizer_step_pre_hooks or optimizer._optimizer_step_post_hooks:
        return False
    if torch_optimizer._global_optimizer_pre_hooks or torch_optimizer._global_optimizer_post_hooks:
        return False
    params = [p for p in group["params"] if p.grad is not None]
    states = [optimizer.state.get(p) for p in params]
    if not params or any(not state for state in states) or any(p.grad.is_sparse or p.is_complex() for p in params):
        return False
    steps = [state["step"] for state in states]
    th._foreach_add_(steps, 1)
    beta1, beta2 = group["betas"]
    kernel = th._fused_adamw_ if group.get("decoupled_weight_decay", False) else th._fused_adam_
    kernel(params, [p.grad for p in params], [state["exp_avg"] for state in states],
           [state["exp_avg_sq"] for state in states], [], steps, amsgrad=False, lr=group["lr"], beta1=beta1, beta2=beta2,
           weight_decay=group["weight_decay"], eps=group["eps"], maximize=False, grad_scale=None, found_inf=None)  # fmt: skip
    return True


class NonFiniteTrainingError(FloatingPointError):
    """Training produced a NaN or infinite loss or Q-value (the exploding-L failure mode of NAF)."""


class NotAQuadQPolicyError(TypeError):
    """A policy class that is not a :class:`QuadQPolicy` (QuadQ needs its quadratic Q-network)."""

    def __init__(self, policy: type) -> None:
        self.policy = policy
        super().__init__(f"policy {policy.__module__}.{policy.__name__} is not a QuadQPolicy; allowed: a name among "
                         f"{sorted(QuadQ.policy_aliases)} or a QuadQPolicy subclass")  # fmt: skip


def _is_int(value: Any, low: int) -> bool:
    return isinstance(value, int | np.integer) and not isinstance(value, bool) and value >= low


def _check_off_policy_arguments(policy: Any, learning_rate: Any, buffer_size: Any, learning_starts: Any, batch_size: Any,
                                train_freq: Any, gradient_steps: Any, n_steps: Any) -> None:  # fmt: skip
    """The base class's arguments, checked where SB3 would train silently wrong or fail only at the first update.

    What SB3 allows on purpose stays allowed: ``gradient_steps=-1`` (as many as the rollout's env steps), a
    learning-rate schedule, a ``train_freq`` tuple in steps or episodes.
    """
    if isinstance(policy, type) and issubclass(policy, BasePolicy) and not issubclass(policy, QuadQPolicy):
        raise NotAQuadQPolicyError(policy)
    if not isinstance(policy, str) and not (isinstance(policy, type) and issubclass(policy, BasePolicy)):
        raise TypeError(f"policy must be a policy name ({sorted(QuadQ.policy_aliases)}) or a policy class, got {policy!r}")
    if not callable(learning_rate) and not (isinstance(learning_rate, Real) and 0 < learning_rate < math.inf):
        raise ValueError(f"learning_rate must be a finite number > 0 or a schedule, got {learning_rate!r}")
    for name, value, low in (("buffer_size", buffer_size, 1), ("batch_size", batch_size, 1), ("n_steps", n_steps, 1)):
        if not _is_int(value, low):
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    if not isinstance(learning_starts, Real) or isinstance(learning_starts, bool) or not learning_starts >= 0:
        raise ValueError(f"learning_starts must be a number >= 0, got {learning_starts!r}")
    if not (_is_int(gradient_steps, 1) or gradient_steps == -1):
        raise ValueError(f"gradient_steps must be an integer >= 1, or -1 (as many as env steps), got {gradient_steps!r}")
    frequency, unit = train_freq if isinstance(train_freq, tuple | list) else (train_freq, "step")
    if not _is_int(frequency, 1) or unit not in ("step", "episode"):
        raise ValueError(f"train_freq must be an integer >= 1 or (n >= 1, 'step' | 'episode'), got {train_freq!r}")


class QuadQ(OffPolicyAlgorithm):
    """
    Quadratic Q-network (QuadQ): Q-learning with a Q-function quadratic in the action.

    Q(s, a) = (μ(s) − a)ᵀ M(s) (μ(s) − a) + V(s) with M negative definite (eq. 3), so the greedy action is μ(s) and
    max_a Q(s', a) = V(s'): the TD target needs no maximisation. The action network μ is PID-shaped (eq. 6-7) when
    the env provides ``control_error`` / ``control_error_rate`` observations, a plain MLP (NAF) otherwise.

    Paper: Wang, Li & Chan, "Quadratic Q-network for Learning Continuous Control for Autonomous Vehicles",
    NeurIPS 2019 ML4AD workshop. NAF: Gu et al., "Continuous Deep Q-Learning with Model-based Acceleration", 2016.

    The defaults are the paper's §5.2 values (Adam, replay memory 2000, batch 64, γ 0.95, hard target update every
    1000 steps, learning rate 0.001 as for the ramp merge). The paper gives neither the exploration noise, nor the
    warm-up, nor the length of pre-training: ours are ``exploration_noise_std=0.1``, ``learning_starts=100`` (as SB3)
    and ``pretrain_steps="auto"``: 1000 gradient steps (the first target-update period), fewer on short runs.

    :param policy: The policy model to use (QuadQPolicy, MlpPolicy, CnnPolicy, MultiInputPolicy)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for Adam, constant or a function of the remaining progress (from 1 to 0)
    :param buffer_size: size of the replay buffer (paper: replay memory 2000)
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update (paper: 64)
    :param tau: the target update coefficient: 1 for a hard copy (paper), < 1 for Polyak averaging. Unlike SB3's
        algorithms, 0 is refused: the target would keep its random initial weights and the TD target never improve;
        to hold the target on purpose, set ``target_update_interval`` beyond the run's gradient steps
    :param gamma: the discount factor (paper: 0.95)
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``)
        Set to ``-1`` means to do as many gradient steps as steps done in the environment during the rollout.
    :param action_noise: the action noise type; ``None`` means Gaussian noise on μ with ``exploration_noise_std``
    :param exploration_noise_std: standard deviation of the default Gaussian exploration noise, in the normalised
        action box (0 disables it); ignored when ``action_noise`` is given. With ``exploration_noise_final_std`` it is
        the initial standard deviation
    :param exploration_noise_final_std: ``None`` (default): the noise keeps ``exploration_noise_std`` throughout.
        Otherwise its standard deviation goes linearly from ``exploration_noise_std`` to this value over the first
        ``exploration_fraction`` of each ``learn()`` call, and stays there (SB3's ``LinearSchedule``, as DQN's
        exploration rate): σ = σ_0 + (σ_final − σ_0) · min(1, progress / exploration_fraction), with progress the
        fraction of the call's steps done. Applies to the default Gaussian noise only, so it cannot be combined with
        ``action_noise``
    :param exploration_fraction: fraction of the ``learn()`` call over which the noise decays, in (0, 1]; used only
        with ``exploration_noise_final_std`` (default 0.1, DQN's)
    :param replay_buffer_class: Replay buffer class to use. If ``None``, it will be automatically selected.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Enable a memory efficient variant of the replay buffer
    :param n_steps: When n_step > 1, uses n-step return for the TD target: y = Σ_{k<K} γ^k r_{t+k} + γ^K (1 − done)
        V_target(s_{t+K}), the window of K ≤ n steps cut at the first done or timeout. SB3's ``NStepReplayBuffer``
        for Box observations; for Dict observations of float32 Boxes (the driving tasks), where SB3 has none,
        :class:`~sb3_quadq.quadq.buffers.FlatDictNStepReplayBuffer`, which samples exactly what SB3's computes
    :param target_update_interval: update the target network every ``target_update_interval`` gradient steps;
        ``None``: 1000 (paper) with a hard copy (``tau=1``), every step with Polyak averaging (``tau<1``)
    :param pretrain_steps: number of initial gradient steps during which only M and V are trained and μ is frozen
        (paper Algorithm 1 and §3.3); all weights are trained jointly afterwards. ``"auto"``: 1000 (the paper's
        schedule), but at most a tenth of the gradient steps of the first ``learn()`` call (0 with ``train_freq`` in
        episodes and a fixed ``gradient_steps``, where that number is not known in advance), so that a short run
        trains μ for most of it; resolved to an integer at that call. Pass ``1000`` for the paper's schedule on any
        budget
    :param loss: ``"mse"`` (paper) or ``"huber"`` TD loss
    :param max_grad_norm: clip the gradient norm to this value (``None``: no clipping, as the paper)
    :param mu_smoothness_coef: λ_T of CAPS' temporal smoothness (Mysore et al., "Regularizing Action Policies for
        Smooth Control with Reinforcement Learning", ICRA 2021): λ_T · mean over the batch of ‖μ(s) − μ(s')‖₂ is added
        to the loss after pre-training, s' being the transition's next observation (s_{t+K} with n-step returns), so
        that the greedy action changes little from one step to the next. A comfort lever: μ trained by the TD loss
        alone can settle on a high-gain PID whose action alternates from step to step (the ramp merge's speed-error
        rate holds the ego's last acceleration). 0 (default): the paper's loss
    :param mirror_augmentation: replace each sampled transition by its left/right mirror image with probability 1/2
        (:mod:`sb3_quadq.quadq.mirror`), so that every lane change also trains the changes to the other side. Needs an
        env that is its own mirror image and says how (a ``mirror_map()`` method: ``LaneChange-v0`` and
        ``LaneChangeJoint-v0`` on their straight three-lane road), Dict observations stored flat (the default replay
        buffer) and no ``VecNormalize``. ``False`` (default): the paper's training
    :param stats_window_size: Window size for the rollout logging
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation (see ``QuadQPolicy``; among
        them ``twin_value``, two V heads whose minimum is the TD target's bootstrap value, as TD3's ``n_critics``)
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run.
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "QuadQPolicy": QuadQPolicy,
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: QuadQPolicy
    q_net: QuadraticQNetwork
    q_net_target: QuadraticQNetwork
    _batch_mirror: BatchMirror | None = None  # set by learn() from the env (mirror_augmentation)

    def __init__(
        self,
        policy: str | type[QuadQPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 2_000,
        learning_starts: int = 100,
        batch_size: int = 64,
        tau: float = 1.0,
        gamma: float = 0.95,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        exploration_noise_std: float = 0.1,
        exploration_noise_final_std: float | None = None,
        exploration_fraction: float = 0.1,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        target_update_interval: int | None = None,
        pretrain_steps: int | str = "auto",
        loss: str = "mse",
        max_grad_norm: float | None = None,
        mu_smoothness_coef: float = 0.0,
        mirror_augmentation: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if target_update_interval is None:
            target_update_interval = 1_000 if tau == 1.0 else 1
        self._check_arguments(gamma, tau, pretrain_steps, target_update_interval, loss, max_grad_norm, exploration_noise_std,
                              mu_smoothness_coef)  # fmt: skip
        self._check_exploration_schedule(exploration_noise_final_std, exploration_fraction, action_noise)
        if not isinstance(mirror_augmentation, bool):
            raise ValueError(f"mirror_augmentation must be True or False, got {mirror_augmentation!r}")
        _check_off_policy_arguments(policy, learning_rate, buffer_size, learning_starts, batch_size, train_freq,
                                    gradient_steps, n_steps)  # fmt: skip
        super().__init__(
            policy,
            env,
            learning_rate,
            buffer_size,
            learning_starts,
            batch_size,
            tau,
            gamma,
            train_freq,
            gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            seed=seed,
            sde_support=False,
            # Checked below, with an error that is both a TypeError and the base class's AssertionError.
            supported_action_spaces=None,
            support_multi_env=True,
        )
        # Without an env (``QuadQ.load(path)``) the base class sets no action_space: the saved one is restored later.
        action_space = getattr(self, "action_space", None)
        if action_space is not None and not isinstance(action_space, spaces.Box):
            raise UnsupportedActionSpaceError(action_space)
        self.target_update_interval = target_update_interval
        self.pretrain_steps = pretrain_steps
        self.loss = loss
        self.max_grad_norm = max_grad_norm
        self.mu_smoothness_coef = mu_smoothness_coef
        self.mirror_augmentation = mirror_augmentation
        self.exploration_noise_std = exploration_noise_std
        self.exploration_noise_final_std = exploration_noise_final_std
        self.exploration_fraction = exploration_fraction

        if _init_setup_model:
            self._setup_model()

    @staticmethod
    def _check_arguments(
        gamma: float,
        tau: float,
        pretrain_steps: int | str,
        target_update_interval: int,
        loss: str,
        max_grad_norm: float | None,
        exploration_noise_std: float,
        mu_smoothness_coef: float,
    ) -> None:
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if not 0.0 < tau <= 1.0:
            raise ValueError(f"tau must be in (0, 1] (1 = hard target update), got {tau}")
        if pretrain_steps != "auto" and (not isinstance(pretrain_steps, int | np.integer) or pretrain_steps < 0):
            raise ValueError(f'pretrain_steps must be an integer >= 0 or "auto", got {pretrain_steps!r}')
        if not isinstance(target_update_interval, int | np.integer) or target_update_interval < 1:
            raise ValueError(f"target_update_interval must be an integer >= 1, got {target_update_interval!r}")
        if loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {loss!r}")
        if max_grad_norm is not None and not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or None, got {max_grad_norm}")
        for name, value in (("exploration_noise_std", exploration_noise_std), ("mu_smoothness_coef", mu_smoothness_coef)):
            if not 0 <= value < math.inf:
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")

    @staticmethod
    def _check_exploration_schedule(final_std: float | None, fraction: float, action_noise: ActionNoise | None) -> None:
        if final_std is None:
            return
        if not 0 <= final_std < math.inf:
            raise ValueError(f"exploration_noise_final_std must be a finite number >= 0 or None, got {final_std}")
        if not 0 < fraction <= 1:
            raise ValueError(f"exploration_fraction must be in (0, 1], got {fraction}")
        if action_noise is not None:
            raise ValueError("exploration_noise_final_std decays the default Gaussian noise: it cannot be combined with "
                             "action_noise (schedule that noise yourself, e.g. in a callback)")  # fmt: skip

    def _setup_model(self) -> None:
        if self.replay_buffer_class is None and flattens_to_one_array(self.observation_space):
            # Dict observations stored flat: a sample is one tensor per batch instead of one per key (same values).
            self.replay_buffer_class = FlatDictReplayBuffer
            if self.n_steps > 1:  # SB3 has no n-step buffer for Dict observations
                self.replay_buffer_class = FlatDictNStepReplayBuffer
                self.replay_buffer_kwargs = {**self.replay_buffer_kwargs, "n_steps": self.n_steps, "gamma": self.gamma}
        with warnings.catch_warnings():
            if self._has_flat_n_step_buffer():
                # SB3 warns that n_steps is ignored with any replay_buffer_class given: not so for this one.
                warnings.filterwarnings("ignore", message=r"`n_steps=\d+` is ignored because a custom")
            super()._setup_model()
        self._create_aliases()
        self._setup_exploration_noise()
        # Running stats of batch norm (in a custom features extractor) are buffers: copied, not averaged, as in TD3.
        self.batch_norm_stats = get_parameters_by_name(self.q_net, ["running_"])
        self.batch_norm_stats_target = get_parameters_by_name(self.q_net_target, ["running_"])
        self._loss_fn = F.mse_loss if self.loss == "mse" else F.smooth_l1_loss

    def _has_flat_n_step_buffer(self) -> bool:
        """Whether the replay buffer is the flat Dict n-step buffer, set up with this model's ``n_steps``."""
        return (
            isinstance(self.replay_buffer_class, type)
            and issubclass(self.replay_buffer_class, FlatDictNStepReplayBuffer)
            and self.replay_buffer_kwargs.get("n_steps") == self.n_steps
        )

    def _setup_exploration_noise(self) -> None:
        """The default Gaussian noise on μ, and its decay schedule when ``exploration_noise_final_std`` is set."""
        final_std = self.exploration_noise_final_std
        self.exploration_noise_schedule = (
            None if final_std is None else LinearSchedule(self.exploration_noise_std, final_std, self.exploration_fraction)
        )
        if self.action_noise is None and (self.exploration_noise_std > 0 or self.exploration_noise_schedule is not None):
            # Gaussian exploration on μ (paper §3.3), in the normalised action box, in its shape: SB3 adds it to the
            # (n_envs, *action_space.shape) actions.
            shape = self.action_space.shape
            self.action_noise = NormalActionNoise(np.zeros(shape), self.exploration_noise_std * np.ones(shape))

    def _update_exploration_noise(self, progress_remaining: float) -> None:
        """Set the std of the default Gaussian noise to the schedule's value (nothing without a schedule)."""
        if self.exploration_noise_schedule is None or self.action_noise is None:
            return
        std = self.exploration_noise_schedule(progress_remaining)
        noises = self.action_noise.noises if isinstance(self.action_noise, VectorizedActionNoise) else [self.action_noise]
        for noise in noises:
            # NormalActionNoise draws normal(_mu, _sigma) and has no setter for sigma.
            noise._sigma = np.full_like(noise._sigma, std)  # type: ignore[attr-defined]
        self.logger.record("rollout/exploration_noise_std", std)

    def _on_step(self) -> None:
        """After each env step (as DQN's exploration rate): the noise std of the schedule, for the next action."""
        self._update_exploration_noise(self._current_progress_remaining)

    def _create_aliases(self) -> None:
        self.q_net = self.policy.q_net
        self.q_net_target = self.policy.q_net_target
        self._q_net_parameters = list(self.q_net.parameters())

    @property
    def pretraining(self) -> bool:
        """Whether the next gradient step is a pre-training step (μ frozen, only M and V trained)."""
        # "auto" is resolved by learn(); a train() call before it does not pre-train.
        return self.pretrain_steps != "auto" and self._n_updates < self.pretrain_steps

    def _planned_gradient_steps(self, total_timesteps: int) -> int | None:
        """Gradient steps a ``learn()`` call up to ``total_timesteps`` will take; ``None`` when episodes decide."""
        env_steps = max(0, total_timesteps - max(self.num_timesteps, int(self.learning_starts)))
        if self.gradient_steps < 0:  # as many as env steps
            return env_steps
        if self.train_freq.unit == TrainFrequencyUnit.STEP:
            return env_steps * self.gradient_steps // (self.train_freq.frequency * self.n_envs)
        return None

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        total_timesteps, callback = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name,
                                                         progress_bar)  # fmt: skip
        if self.pretrain_steps == "auto":
            planned = self._planned_gradient_steps(total_timesteps)
            fraction = 0 if planned is None else int(AUTO_PRETRAIN_FRACTION * planned)
            self.pretrain_steps = min(PAPER_PRETRAIN_STEPS, fraction)
        self._batch_mirror = self._make_batch_mirror() if self.mirror_augmentation else None
        # The first action of the call already has the std of the call's start (the previous call ended decayed).
        self._update_exploration_noise(1.0 - self.num_timesteps / total_timesteps if total_timesteps > 0 else 1.0)
        return total_timesteps, callback

    def _make_batch_mirror(self) -> BatchMirror:
        """The env's left/right mirror, applied to this model's replayed batches (``mirror_augmentation``)."""
        assert self.env is not None
        try:
            mirror = self.env.env_method("mirror_map", indices=[0])[0]
        except AttributeError:
            spec = self.env.get_attr("spec", indices=[0])[0]
            raise ValueError(
                f"mirror_augmentation=True needs an env with a mirror_map() method (LaneChange-v0, LaneChangeJoint-v0), "
                f"got {spec.id if spec is not None else self.env}"
            ) from None
        if not isinstance(self.replay_buffer, FlatDictReplayBuffer) or self._vec_normalize_env is not None:
            raise ValueError(
                "mirror_augmentation=True needs the default replay buffer of Dict observations (a FlatDictReplayBuffer) "
                f"and no VecNormalize, got {type(self.replay_buffer).__name__} and {self._vec_normalize_env}"
            )
        return BatchMirror(mirror, self.replay_buffer.obs_shape, self.device)

    def td_target(self, replay_data: ReplayBufferSamples) -> th.Tensor:
        """
        y = r + γ (1 − done) V_target(s'): the max over a' of the target Q is V_target(s') by eq. 3.

        With n-step returns r is the discounted sum of the window's rewards and γ is ``replay_data.discounts`` (γ^K,
        K the window's length). With two V heads (``twin_value``) V_target(s') = min(V_1'(s'), V_2'(s')), the clipped
        double estimate of TD3 (``QuadraticQNetwork.state_value``).
        """
        discounts = replay_data.discounts if replay_data.discounts is not None else self.gamma
        with th.no_grad():
            next_value = self.q_net_target.state_value(replay_data.next_observations)
            return replay_data.rewards + (1 - replay_data.dones) * discounts * next_value

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update learning rate according to lr schedule
        self._update_learning_rate(self.policy.optimizer)

        losses = []
        with flush_denormals():
            for _ in range(gradient_steps):
                replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
                if self._batch_mirror is not None:
                    replay_data = self._batch_mirror(replay_data)
                target = self.td_target(replay_data)
                pretraining = self.pretraining
                out = self.q_net(replay_data.observations, replay_data.actions, freeze_mu=pretraining)
                loss = self.td_loss(out["q"], target)
                penalty = None if pretraining else self.q_net.mu_bound_penalty(out["heads"])
                if penalty is not None:
                    loss = loss + penalty
                if self.mu_smoothness_coef > 0 and not pretraining:
                    smoothness = self.mu_smoothness(out["mu"], replay_data.next_observations)
                    loss = loss + self.mu_smoothness_coef * smoothness
                loss_value = loss.item()
                if not math.isfinite(loss_value):
                    self._raise_non_finite(loss_value, out, target)
                losses.append(loss_value)
                self._gradient_step(loss)

        if losses:
            self._record_train_stats(np.mean(losses), out, penalty, pretraining)
            if self.mu_smoothness_coef > 0:
                self.logger.record("train/mu_smoothness", 0.0 if pretraining else smoothness.item())

    def mu_smoothness(self, mu: th.Tensor, next_observations: PyTorchObs) -> th.Tensor:
        """
        L_T = mean over the batch of ‖μ(s) − μ(s')‖₂, CAPS' temporal smoothness; both μ(s) and μ(s') get its gradient.

        :param mu: μ(s) of the batch (the forward pass's), shape (batch, n_actions)
        :param next_observations: the batch's next observations s'
        """
        return th.linalg.vector_norm(mu - self.q_net.mu_alone(next_observations), dim=1).mean()

    def td_loss(self, q: th.Tensor, target: th.Tensor) -> th.Tensor:
        """
        Σ_i loss(Q_i(s, a), y): one term per V head (two with ``twin_value``, summed as TD3 sums its critics' losses).

        :param q: Q_i(s, a) of each V head, shape (batch, n_value_heads)
        :param target: the TD target y, shape (batch, 1)
        """
        if q.shape[1] == 1:
            return self._loss_fn(q, target)
        return sum(self._loss_fn(q_i, target) for q_i in q.split(1, dim=1))  # type: ignore[return-value]

    def _gradient_step(self, loss: th.Tensor) -> None:
        """Back-propagate the loss, step the optimizer, update the target network every ``target_update_interval``."""
        for param in self._q_net_parameters:  # optimizer.zero_grad(set_to_none=True) without its hooks: 0.07 ms less
            param.grad = None
        loss.backward()
        if self.max_grad_norm is not None:
            th.nn.utils.clip_grad_norm_(self._q_net_parameters, self.max_grad_norm)
        if not fused_adam_step(self.policy.optimizer):
            self.policy.optimizer.step()
        self._n_updates += 1
        if self._n_updates % self.target_update_interval == 0:
            polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
            polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

    def _record_train_stats(self, loss: float, out: dict, penalty: th.Tensor | None, pretraining: bool) -> None:
        l_mat, mu = out["l"], out["mu"]
        with th.no_grad():
            # Sums, scaled after one conversion to Python floats for all of them: at every train call, so few ops.
            values = [out["q"].mean(), out["value"].mean(), l_mat.square().sum(), (mu.abs() > 0.99).sum()]
            if penalty is not None:
                values.append(penalty.detach())
            q_mean, value_mean, l_squared, n_saturated, *rest = th.stack(values).tolist()
        penalty_mean = rest[0] if rest else 0.0
        # Mean eigenvalue of M = trace(M) / n = −½ ‖L‖²_F / n, over the batch.
        m_eig = -0.5 * l_squared / (len(l_mat) * self.q_net.action_dim)
        saturated = n_saturated / mu.numel()
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", loss)
        self.logger.record("train/q_mean", q_mean)
        self.logger.record("train/value_mean", value_mean)
        self.logger.record("train/m_eigenvalue_mean", m_eig)
        self.logger.record("train/mu_saturated_fraction", saturated)
        self.logger.record("train/mu_bound_penalty", penalty_mean)
        self.logger.record("train/pretraining", int(pretraining))

    def _raise_non_finite(self, loss_value: float, out: dict[str, th.Tensor], target: th.Tensor) -> None:
        quantities = {"Q(s,a)": out["q"], "V(s)": out["value"], "mu(s)": out["mu"], "L(s)": out["l"], "TD target": target}
        bad = [name for name, value in quantities.items() if not th.isfinite(value).all()]
        raise NonFiniteTrainingError(
            f"Non-finite TD loss ({loss_value}) at gradient step {self._n_updates + 1}; non-finite quantities: "
            f"{', '.join(bad) or 'none (overflow in the loss)'}; largest |L(s)| entry: {out['l'].abs().max().item():.3g}. "
            "Training stopped before applying the update. Lower the learning rate, set max_grad_norm or loss='huber', "
            "or scale the rewards."
        )

    def learn(
        self: SelfQuadQ,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "QuadQ",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfQuadQ:
        if not isinstance(total_timesteps, Real) or isinstance(total_timesteps, bool) or not 0 <= total_timesteps < math.inf:
            raise ValueError(f"total_timesteps must be a number >= 0 (e.g. 600_000 or 6e5), got {total_timesteps!r}")
        return super().learn(
            total_timesteps=int(total_timesteps),
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    @classmethod
    def load(cls: type[SelfQuadQ], path: str | pathlib.Path | io.BufferedIOBase, env: GymEnv | None = None,
             device: th.device | str = "auto", custom_objects: dict[str, Any] | None = None, print_system_info: bool = False,
             force_reset: bool = True, **kwargs: Any) -> SelfQuadQ:  # fmt: skip
        """As SB3's ``load``, with the file named when it is missing and when it holds another algorithm's model."""
        candidates = (pathlib.Path(path), pathlib.Path(f"{path}.zip")) if isinstance(path, str | pathlib.Path) else ()
        if candidates and not any(p.is_file() for p in candidates):
            raise FileNotFoundError(f"No saved model at {path} (nor {path}.zip)")
        try:
            return super().load(path, env=env, device=device, custom_objects=custom_objects,
                                print_system_info=print_system_info, force_reset=force_reset, **kwargs)  # fmt: skip
        except NotAQuadQPolicyError as error:  # SB3 rebuilds the model with the file's policy class
            policy = error.policy
            raise ValueError(
                f"{path} holds a model with policy {policy.__module__}.{policy.__name__}, not a QuadQ model: load it "
                "with its own algorithm class (e.g. stable_baselines3.TD3.load)"
            ) from None

    def _excluded_save_params(self) -> list[str]:
        # The batch norm stats are views of the policy's buffers, rebuilt by _setup_model.
        return [*super()._excluded_save_params(), "q_net", "q_net_target", "_loss_fn", "batch_norm_stats",
                "batch_norm_stats_target", "_q_net_parameters", "_batch_mirror"]  # fmt: skip

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts = ["policy", "policy.optimizer"]
        return state_dicts, []
