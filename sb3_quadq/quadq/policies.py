"""Policies and networks of the Quadratic Q-network (Wang, Li & Chan 2019, eq. 3, 6, 7 and Fig. 1)."""

import itertools
import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel, BasePolicy
from stable_baselines3.common.preprocessing import get_obs_shape
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, CombinedExtractor, FlattenExtractor, NatureCNN
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import is_vectorized_observation
from torch import nn
from torch.nn import functional as F

from sb3_quadq.quadq.buffers import FlatDictObs, column_layout, flattens_to_one_array

CONTROL_ERROR_KEY = "control_error"
CONTROL_ERROR_RATE_KEY = "control_error_rate"
ACTION_NETS = ("auto", "pid", "mlp")
M_STRUCTURES = ("full", "diagonal")
PID_HEADS = ("a_max", "beta_sen", "t_trs")
MU_HEADS = ("mu", *PID_HEADS)
#: The V heads: V_1 alone (paper), or V_1 and V_2 with ``twin_value``.
VALUE_HEADS = ("value", "value_2")


class UnsupportedActionSpaceError(TypeError, AssertionError):
    """
    QuadQ needs a continuous Box action space (the Q-function is quadratic in the action).

    Also an ``AssertionError``, what SB3's algorithms raise for an unsupported action space, so that code written
    against SB3 catches it the same way.
    """

    def __init__(self, action_space: spaces.Space) -> None:
        self.action_space = action_space
        super().__init__(
            f"QuadQ needs a continuous Box action space (the Q-function is quadratic in the action), got {action_space}"
        )


def has_control_error(observation_space: spaces.Space) -> bool:
    """Whether an observation space follows the PID observation contract (a Dict with the control-error keys)."""
    return (
        isinstance(observation_space, spaces.Dict)
        and CONTROL_ERROR_KEY in observation_space.spaces
        and CONTROL_ERROR_RATE_KEY in observation_space.spaces
    )


def pid_action(
    control_error: th.Tensor,
    control_error_rate: th.Tensor,
    a_max: th.Tensor,
    beta_sen: th.Tensor,
    t_trs: th.Tensor,
    error_to_action: th.Tensor,
    action_zero: th.Tensor | float | None = None,
    range_pos: th.Tensor | float | None = None,
    range_neg: th.Tensor | float | None = None,
    rate_mask: th.Tensor | float | None = None,
) -> th.Tensor:
    """
    The PID-shaped action of the paper's action network, in the normalised action box.

    ``a_tmp = f(Δs) / T_trs² + f'(Δs) / T_trs`` (eq. 6), one term per error channel, mapped onto the action
    dimensions by ``error_to_action``; ``a = a_max · tanh(β_sen · a_tmp)`` (eq. 7), shifted so that ``a_tmp = 0``
    gives the physical zero action and scaled by the room left in the box on the side of its sign.

    :param control_error: Δs, shape (batch, n_errors)
    :param control_error_rate: f'(Δs), shape (batch, n_errors)
    :param a_max: maximum action as a fraction of the room in the box, in (0, 1), shape (batch, n_actions)
    :param beta_sen: sensitivity, > 0, shape (batch, n_actions)
    :param t_trs: transition time, > 0, shape (batch, n_errors)
    :param error_to_action: (n_actions, n_errors) matrix that sums error channels into action dimensions
    :param action_zero: the physical zero action in the normalised box, shape (n_actions,); ``None``: 0
    :param range_pos: room in the box above ``action_zero``; ``None``: 1 (with ``range_neg``)
    :param range_neg: room in the box below ``action_zero``
    :param rate_mask: per error channel, 1 keeps the derivative term f'(Δs) / T_trs, 0 drops it, shape (n_errors,);
        ``None``: every channel keeps it
    :return: the action μ(s), shape (batch, n_actions), inside [-1, 1]
    """
    # A None skips an op that would multiply by 1 or add 0 (the same values): 5 ops fewer on a box centred on zero.
    rate_term = control_error_rate if rate_mask is None else rate_mask * control_error_rate
    a_tmp = (control_error / t_trs**2 + rate_term / t_trs) @ error_to_action.T  # eq. 6
    scale = a_max if range_pos is None else th.where(a_tmp >= 0, range_pos, range_neg) * a_max
    action = scale * th.tanh(beta_sen * a_tmp)  # eq. 7
    return action if action_zero is None else action_zero + action


def check_finite(observation: np.ndarray | dict[str, np.ndarray]) -> None:
    """Raise ``ValueError`` for a float observation with a NaN or an inf, naming the Dict key."""
    for key, value in observation.items() if isinstance(observation, dict) else [(None, observation)]:
        array = np.asarray(value)
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            where = f" (key {key!r})" if key is not None else ""
            raise ValueError(f"The observation{where} is not finite (NaN or inf): {array!r}")


def _as_list(value: object) -> list:
    if isinstance(value, np.ndarray):
        return value.tolist() if value.ndim == 1 else [value.tolist()]  # a 2-D array stays one (refused) entry
    return list(value) if isinstance(value, list | tuple) else [value]


def _is_number(value: object) -> bool:
    """A real number, not a bool."""
    return isinstance(value, int | float | np.integer | np.floating) and not isinstance(value, bool)


def _check_layers(name: str, layers: object) -> None:
    """Hidden layer sizes: a list of integers >= 1 (an empty list: no hidden layer)."""
    valid = isinstance(layers, list | tuple) and all(
        isinstance(size, int | np.integer) and not isinstance(size, bool) and size >= 1 for size in layers
    )
    if not valid:
        raise ValueError(f"{name} must be a list of hidden layer sizes, each an integer >= 1, got {layers!r}")


class StackedMLP(nn.Module):
    """
    Several MLPs with the same hidden layers, evaluated together as one batched network.

    Each layer is one ``baddbmm`` over the stacked weights of all sub-networks, and all weights live in one flat
    parameter: at the batch sizes of the paper the cost of an update is set by operator dispatch, not arithmetic, so
    fewer and larger ops (in the forward pass, the backward pass and the optimizer step) are faster. Output layers are
    padded to the largest output size. Each sub-network is initialised as ``nn.Linear`` would initialise it.

    :param in_dim: input size, shared by all sub-networks
    :param net_arch: hidden layer sizes, shared by all sub-networks
    :param out_dims: output size of each sub-network
    :param activation_fn: activation between layers
    """

    def __init__(self, in_dim: int, net_arch: list[int], out_dims: list[int], activation_fn: type[nn.Module]) -> None:
        super().__init__()
        self.n_nets = len(out_dims)
        self.out_dims = list(out_dims)
        sizes = [in_dim, *net_arch, max(out_dims)]
        self.shapes: list[tuple[int, ...]] = []
        chunks = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            for shape in ((self.n_nets, fan_in, fan_out), (self.n_nets, 1, fan_out)):
                self.shapes.append(shape)
                chunks.append(th.empty(shape).uniform_(-bound, bound).flatten())
        self.numels = [math.prod(shape) for shape in self.shapes]
        self.flat = nn.Parameter(th.cat(chunks))
        self.activation = activation_fn()

    def layers(self, flat: th.Tensor | None = None) -> list[tuple[th.Tensor, th.Tensor]]:
        """(weight, bias) of each layer, as views of the flat parameter: shapes (n_nets, in, out) and (n_nets, 1, out)."""
        chunks = th.split(self.flat if flat is None else flat, self.numels)
        tensors = [chunk.view(shape) for chunk, shape in zip(chunks, self.shapes, strict=True)]
        return list(zip(tensors[0::2], tensors[1::2], strict=True))

    def forward(self, x: th.Tensor, select: slice | None = None) -> list[th.Tensor]:
        """
        :param x: input, shape (batch, in_dim)
        :param select: evaluate only these sub-networks (e.g. V alone for the TD target)
        :return: one output per sub-network evaluated, shape (batch, out_dim)
        """
        indices = range(self.n_nets) if select is None else range(self.n_nets)[select]
        if not th.is_grad_enabled() or not (self.flat.requires_grad or x.requires_grad):
            with th.no_grad():  # acting and the TD target: views of the weights made once, 7 ops fewer a call
                return self._outputs(self._last_layer(x, self._plain_layers(select)), indices)
        layers = self.layers()
        if select is not None:
            layers = [(weight[select], bias[select]) for weight, bias in layers]
        return self._outputs(self._last_layer(x, layers), indices)

    def _plain_layers(self, select: slice | None) -> list[tuple[th.Tensor, th.Tensor]]:
        """The layers as views of the flat parameter's data, cached (the optimizer updates it in place)."""
        # Keyed by the storage (``.to()`` and ``.double()`` give the parameter new data), then by the selection.
        storage = (self.flat.data_ptr(), self.flat.dtype, self.flat.device)
        cache = self.__dict__.get("_plain_layer_cache")
        if cache is None or cache[0] != storage:
            cache = self.__dict__["_plain_layer_cache"] = (storage, {None: self.layers(self.flat.detach())})
        key = None if select is None else (select.start, select.stop, select.step)
        if key not in cache[1]:
            cache[1][key] = [(weight[select], bias[select]) for weight, bias in cache[1][None]]
        return cache[1][key]

    def __getstate__(self) -> dict[str, Any]:
        # A pickled or deep-copied network rebuilds its views of its own parameter.
        state = self.__dict__.copy()
        state.pop("_plain_layer_cache", None)
        return state

    def _last_layer(self, x: th.Tensor, layers: list[tuple[th.Tensor, th.Tensor]]) -> th.Tensor:
        """The sub-networks' outputs, shape (n_nets, batch, max out_dim)."""
        hidden = x.unsqueeze(0).expand(len(layers[0][0]), -1, -1)
        for i, (weight, bias) in enumerate(layers):
            hidden = th.baddbmm(bias, hidden, weight)
            if i < len(layers) - 1:
                hidden = self.activation(hidden)
        return hidden

    def _outputs(self, out: th.Tensor, indices: range) -> list[th.Tensor]:
        # One unbind for all sub-networks, a slice only where the output is padded: 25 us less when acting.
        width = out.shape[2]
        outputs = zip(out.unbind(0), (self.out_dims[k] for k in indices), strict=True)
        return [o if out_dim == width else o[:, :out_dim] for o, out_dim in outputs]


class QuadraticQNetwork(BaseModel):
    """
    Q(s, a) = (μ(s) − a)ᵀ M(s) (μ(s) − a) + V(s) (paper eq. 3), in the normalised action box.

    M(s) = −½ L(s) L(s)ᵀ with L lower-triangular and a positive diagonal (softplus + ``m_diag_min``), so M is negative
    definite and max_a Q(s, a) = Q(s, μ(s)) = V(s). Softplus grows linearly, not exponentially: the exploding-L-diagonal
    failure of NAF implementations that use ``exp`` does not arise from the parameterisation.

    The action network μ is either the paper's PID network (three MLPs for a_max, β_sen, T_trs, combined by eq. 6-7)
    or a plain MLP with a tanh output (NAF, Gu et al. 2016). Both keep μ inside the box, and with M negative definite μ
    is Q's unconstrained maximiser, so Q(s, μ) = V(s) is also the maximum over the box, for any number of action
    dimensions and a full M (whose off-diagonal terms couple, e.g., steering and speed): V(s') really is the max.

    With ``twin_value`` there are two V heads sharing μ and M: Q_i(s, a) = (μ(s) − a)ᵀ M(s) (μ(s) − a) + V_i(s), so
    Q_i(s, μ(s)) = V_i(s) for each, and ``state_value`` is min(V_1(s), V_2(s)), the bootstrap value of the TD target
    (clipped double Q-learning, Fujimoto et al. 2018, with max_a Q_i = V_i needing no target action).

    :param observation_space: Observation space
    :param action_space: Action space (Box)
    :param features_extractor: Features extractor of the M and V heads, and of the μ heads unless
        ``mu_features_extractor`` is given
    :param features_dim: Number of features
    :param net_arch: Hidden layers of each head: ``{"m": [...], "value": [...], "mu": [...]}``; ``"mu"`` is the MLP
        action network, or each of the three PID networks unless ``"a_max"``, ``"beta_sen"``, ``"t_trs"`` are given;
        ``"value"`` is each V head
    :param activation_fn: Activation function
    :param action_net: ``"pid"`` or ``"mlp"`` (resolved from ``"auto"`` by the policy)
    :param m_structure: ``"full"`` (lower-triangular L) or ``"diagonal"``
    :param m_diag_min: Lower bound of L's diagonal, so that M stays strictly negative definite
    :param pid_t_trs_min: Lower bound of the transition time T_trs (keeps eq. 6 away from division by zero): one
        value for every control-error channel, or a list with one per channel
    :param pid_error_to_action: (n_actions, n_errors) map of error channels to action dimensions; ``None``: consecutive
        blocks of n_errors / n_actions channels per action, in order (all channels into a single action; channel i to
        action i when the counts match; the joint driving tasks' two lateral then two longitudinal channels)
    :param pid_rate_mask: Per error channel, 1 keeps eq. 6's derivative term f'(Δs) / T_trs and 0 drops it (a P term
        only); ``None``: every channel keeps it (the paper)
    :param excluded_features: Entries of the Dict observation that no head reads, ``{key: [flat indices]}`` (eq. 6
        still reads the control error and its rate, see ``pid_rate_mask``); ``None``: the heads read everything
    :param mu_preactivation_bound: Bound b on the raw μ outputs (a_max and the MLP's tanh input: |x| ≤ b; β_sen and
        T_trs: x ≥ −b) enforced by the penalty ``mu_bound_penalty``; ``None`` disables it
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param mu_features_extractor: A features extractor of the μ heads alone (same ``features_dim``); ``None``: they
        share ``features_extractor``
    :param twin_value: Two V heads V_1, V_2 (see above) instead of one
    :param pid_t_trs_groups: Per control-error channel, the index of the T_trs it uses: channels with the same index
        share one output of the T_trs head (eq. 6's single T_trs for the channels of one action); ``None``: one T_trs
        per channel
    :param pid_a_max_min: Lower bound of a_max: one value for every action dimension, or one per dimension, in [0, 1)
    :param pid_t_trs_max: Upper bound of T_trs: one value for every control-error channel, or one per channel
        (``None`` for an unbounded one); each above its ``pid_t_trs_min``. ``None``: unbounded
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: dict[str, list[int]],
        activation_fn: type[nn.Module] = nn.ReLU,
        action_net: str = "pid",
        m_structure: str = "full",
        m_diag_min: float = 1e-3,
        pid_t_trs_min: float | list[float] = 0.1,
        pid_error_to_action: list[list[float]] | None = None,
        mu_preactivation_bound: float | None = 5.0,
        normalize_images: bool = True,
        mu_features_extractor: BaseFeaturesExtractor | None = None,
        twin_value: bool = False,
        pid_rate_mask: list[float] | None = None,
        excluded_features: dict[str, list[int]] | None = None,
        pid_t_trs_groups: list[int] | None = None,
        pid_a_max_min: float | list[float] = 0.0,
        pid_t_trs_max: float | list[float | None] | None = None,
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.mu_features_extractor = mu_features_extractor
        self.mu_preactivation_bound = mu_preactivation_bound
        self.action_dim = int(np.prod(action_space.shape))
        self.action_net = action_net
        self.m_structure = m_structure
        self.m_diag_min = m_diag_min
        self.pid_t_trs_min = pid_t_trs_min
        if excluded_features is None:
            self.feature_keep: th.Tensor | None = None
        else:
            keep = self._kept_feature_columns(excluded_features, features_extractor)
            self.register_buffer("feature_keep", th.as_tensor(keep, dtype=th.long), persistent=False)
            features_dim = len(keep)
        self.features_dim = features_dim
        self._build_m_layout()

        # The V heads side by side (one slice of a stacked network when their layers match, evaluated alone for V).
        self.value_heads = VALUE_HEADS if twin_value else VALUE_HEADS[:1]
        out_dims = {"m": self.n_l_entries, **dict.fromkeys(self.value_heads, 1)}
        if action_net == "pid":
            n_errors = int(np.prod(observation_space[CONTROL_ERROR_KEY].shape))
            t_trs_group = self._t_trs_groups(pid_t_trs_groups, n_errors)
            n_t_trs = n_errors if t_trs_group is None else int(t_trs_group.max()) + 1
            out_dims.update(a_max=self.action_dim, beta_sen=self.action_dim, t_trs=n_t_trs)
            self.register_buffer("error_to_action", self._error_to_action_matrix(pid_error_to_action, n_errors))
            # Not persistent: rebuilt from the constructor argument, so models saved before the option load as they were.
            self.register_buffer("rate_mask", self._rate_mask(pid_rate_mask, n_errors), persistent=False)
            self.full_rate = bool(self.rate_mask.all())
            self.register_buffer("t_trs_min", self._t_trs_min(pid_t_trs_min, n_errors), persistent=False)
            self.register_buffer("t_trs_group", t_trs_group, persistent=False)
            self.register_buffer("a_max_min", self._a_max_min(pid_a_max_min, self.action_dim), persistent=False)
            self._register_t_trs_max(pid_t_trs_max, self.t_trs_min)
            self._register_action_zero(action_space)
        else:
            out_dims["mu"] = self.action_dim
        self.head_names = list(out_dims)
        # Heads with the same hidden layers and the same input features are evaluated as one stacked network.
        groups: dict[tuple[tuple[int, ...], bool], list[str]] = {}
        for name in self.head_names:
            own_features = mu_features_extractor is not None and name in MU_HEADS
            arch = net_arch["value" if name in VALUE_HEADS else name]
            groups.setdefault((tuple(arch), own_features), []).append(name)
        self.groups = list(groups.values())
        self.group_mu_features = [own_features for _, own_features in groups]
        self.head_nets = nn.ModuleList(
            StackedMLP(self.features_dim, list(arch), [out_dims[name] for name in names], activation_fn)
            for (arch, _), names in groups.items()
        )

    def _build_m_layout(self) -> None:
        n = self.action_dim
        if self.m_structure == "diagonal" or n == 1:
            self.n_l_entries = n
            self.diagonal = True
            return
        self.diagonal = False
        rows, cols = th.tril_indices(n, n)
        self.n_l_entries = len(rows)
        # Scatter matrix from the packed lower-triangular entries to the flattened n×n L.
        scatter = th.zeros(self.n_l_entries, n * n)
        scatter[th.arange(self.n_l_entries), rows * n + cols] = 1.0
        self.register_buffer("l_scatter", scatter)
        self.register_buffer("l_diag_mask", rows == cols)

    def _error_to_action_matrix(self, matrix: list[list[float]] | None, n_errors: int) -> th.Tensor:
        if matrix is not None:
            result = th.as_tensor(matrix, dtype=th.float32)
            if result.shape != (self.action_dim, n_errors):
                raise ValueError(
                    f"pid_error_to_action must have shape (n_actions, n_errors) = ({self.action_dim}, {n_errors}), "
                    f"got {tuple(result.shape)}"
                )
            return result
        if n_errors % self.action_dim == 0:
            # Consecutive blocks, in action order: one action takes every channel, n actions and n channels pair up,
            # and the joint tasks' [lateral, lateral, longitudinal, longitudinal] feed [yaw, acceleration].
            return th.repeat_interleave(th.eye(self.action_dim), n_errors // self.action_dim, dim=1)
        raise ValueError(
            f"The PID action network cannot map {n_errors} control-error channels onto {self.action_dim} action "
            "dimensions by itself (the default needs a whole number of channels per action): pass "
            "policy_kwargs=dict(pid_error_to_action=...) with an (n_actions, n_errors) matrix"
        )

    def _kept_feature_columns(self, excluded: dict[str, list[int]], extractor: BaseFeaturesExtractor) -> list[int]:
        """Columns of the flattened Dict observation (``CombinedExtractor``'s features) that the heads read."""
        space = self.observation_space
        if not (flattens_to_one_array(space) and type(extractor) is CombinedExtractor):
            raise ValueError("excluded_features needs a Dict observation of float32 Boxes and the default CombinedExtractor "
                             f"(its features are the flattened keys); got {space} and {type(extractor).__name__}")  # fmt: skip
        layout = column_layout({key: sub.shape for key, sub in space.spaces.items()})
        dropped = set()
        for key, indices in excluded.items():
            if key not in layout:
                raise ValueError(f"excluded_features: unknown observation key {key!r}; allowed: {list(layout)}")
            columns = layout[key][0]
            size = columns.stop - columns.start
            if not all(isinstance(i, int) and 0 <= i < size for i in indices):
                raise ValueError(f"excluded_features[{key!r}]: flat indices in [0, {size}), got {indices!r}")
            dropped.update(columns.start + i for i in indices)
        n_columns = max(columns.stop for columns, _ in layout.values())
        return [c for c in range(n_columns) if c not in dropped]

    @staticmethod
    def _rate_mask(mask: list[float] | None, n_errors: int) -> th.Tensor:
        if mask is None:
            return th.ones(n_errors)
        result = th.as_tensor(mask, dtype=th.float32)
        if result.shape != (n_errors,) or not bool(((result == 0) | (result == 1)).all()):
            raise ValueError(f"pid_rate_mask must be a list of {n_errors} values, each 0 or 1 (one per control-error "
                             f"channel), got {mask!r}")  # fmt: skip
        return result

    @staticmethod
    def _t_trs_min(t_min: float | list[float], n_errors: int) -> th.Tensor:
        result = th.as_tensor(t_min, dtype=th.float32).flatten()
        if result.numel() == 1:
            return result.expand(n_errors).clone()
        if result.shape != (n_errors,):
            raise ValueError(f"pid_t_trs_min must be one value or a list of {n_errors} (one per control-error channel), "
                             f"got {t_min!r}")  # fmt: skip
        return result

    @staticmethod
    def _t_trs_groups(groups: list[int] | None, n_errors: int) -> th.Tensor | None:
        if groups is None:
            return None
        valid = (
            isinstance(groups, list | tuple)
            and len(groups) == n_errors
            and all(isinstance(g, int | np.integer) and not isinstance(g, bool) for g in groups)
            and sorted(set(groups)) == list(range(max(groups) + 1))
        )
        if not valid:
            raise ValueError(f"pid_t_trs_groups must be a list of {n_errors} integers (one per control-error channel) "
                             f"that use every index from 0 to their maximum, got {groups!r}")  # fmt: skip
        return th.as_tensor(groups, dtype=th.long)

    @staticmethod
    def _a_max_min(a_min: float | list[float], n_actions: int) -> th.Tensor | None:
        entries = _as_list(a_min)
        values = np.array([v if _is_number(v) else np.nan for v in entries], dtype=float)
        if values.size not in (1, n_actions) or not ((values >= 0) & (values < 1)).all():
            raise ValueError(f"pid_a_max_min must be in [0, 1), one value or a list of {n_actions} (one per action "
                             f"dimension), got {a_min!r}")  # fmt: skip
        if not values.any():
            return None  # the paper's a_max = sigmoid(x): no extra op
        return th.as_tensor(np.broadcast_to(values, (n_actions,)).copy(), dtype=th.float32)

    def _register_t_trs_max(self, t_max: float | list[float | None] | None, t_min: th.Tensor) -> None:
        if t_max is None:
            self.t_trs_capped = None
            return
        entries = _as_list(t_max)
        values = np.array([np.inf if v is None else v if _is_number(v) else np.nan for v in entries], dtype=float)
        n_errors = len(t_min)
        if values.size not in (1, n_errors) or not (values > t_min.numpy()).all():
            raise ValueError(f"pid_t_trs_max must be above pid_t_trs_min, one value or a list of {n_errors} (one per "
                             f"control-error channel, None for no bound), got {t_max!r}")  # fmt: skip
        values = np.broadcast_to(values, (n_errors,))
        capped = np.isfinite(values)
        # Uncapped channels get a finite stand-in: th.where would turn an infinite branch's zero gradient into NaN.
        span = np.where(capped, values - t_min.numpy(), 1.0)
        self.register_buffer("t_trs_span", th.as_tensor(span, dtype=th.float32), persistent=False)
        self.register_buffer("t_trs_capped", th.as_tensor(capped), persistent=False)

    def _register_action_zero(self, action_space: spaces.Box) -> None:
        low, high = action_space.low.flatten(), action_space.high.flatten()
        # The physical zero action in the normalised box (centre when zero is outside the bounds).
        zero = np.where((low < 0) & (high > 0), 2.0 * (0.0 - low) / (high - low) - 1.0, 0.0)
        self.register_buffer("action_zero", th.as_tensor(zero, dtype=th.float32))
        self.register_buffer("range_pos", th.as_tensor(1.0 - zero, dtype=th.float32))
        self.register_buffer("range_neg", th.as_tensor(1.0 + zero, dtype=th.float32))
        self.zero_centred = not zero.any()  # then eq. 7 needs neither the shift nor the room on each side

    def extract_features(self, obs: PyTorchObs, features_extractor: BaseFeaturesExtractor) -> th.Tensor:  # type: ignore[override]
        # A FlatDictObs already holds what CombinedExtractor computes: one copy and several ops fewer per batch.
        if isinstance(obs, FlatDictObs) and getattr(features_extractor, "flattens_dict", False):
            features = obs.flat
        else:
            features = super().extract_features(obs, features_extractor)
        return features if self.feature_keep is None else features.index_select(1, self.feature_keep)

    def heads(self, obs: PyTorchObs, names: tuple[str, ...] | None = None) -> dict[str, th.Tensor]:
        """
        Raw outputs of the heads (before the positivity transforms).

        :param obs: Observations
        :param names: evaluate only these heads (those of a stacked network that lie between them are evaluated too);
            ``None``: every head
        """
        features: dict[bool, th.Tensor] = {}
        outputs: dict[str, th.Tensor] = {}
        for group, net, own in zip(self.groups, self.head_nets, self.group_mu_features, strict=True):
            indices = [k for k, name in enumerate(group) if names is None or name in names]
            if not indices:
                continue
            if own not in features:
                features[own] = self.extract_features(obs, self.mu_features_extractor if own else self.features_extractor)
            select = slice(indices[0], indices[-1] + 1)
            every = len(indices) == len(group)  # no slicing of the weights (and of their gradients) then
            outputs.update(zip(group[select], net(features[own], None if every else select), strict=True))
        return outputs

    def raw_t_trs(self, heads: dict[str, th.Tensor]) -> th.Tensor:
        """The T_trs head's raw output per control-error channel (channels of one ``pid_t_trs_groups`` index share it)."""
        return heads["t_trs"] if self.t_trs_group is None else heads["t_trs"].index_select(1, self.t_trs_group)

    def pid_terms(self, heads: dict[str, th.Tensor]) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
        """
        a_max ∈ [``pid_a_max_min``, 1), β_sen > 0 and T_trs ≥ ``pid_t_trs_min`` (per channel, shared by
        ``pid_t_trs_groups``), below ``pid_t_trs_max`` where it is set.
        """
        a_max = th.sigmoid(heads["a_max"])
        if self.a_max_min is not None:
            a_max = self.a_max_min + (1.0 - self.a_max_min) * a_max
        beta_sen = F.softplus(heads["beta_sen"]) + 1e-4
        raw_t_trs = self.raw_t_trs(heads)
        t_trs = self.t_trs_min + F.softplus(raw_t_trs)
        if self.t_trs_capped is not None:
            t_trs = th.where(self.t_trs_capped, self.t_trs_min + self.t_trs_span * th.sigmoid(raw_t_trs), t_trs)
        return a_max, beta_sen, t_trs

    def mu_from_heads(self, obs: PyTorchObs, heads: dict[str, th.Tensor]) -> th.Tensor:
        """The greedy action μ(s) in [-1, 1]."""
        if self.action_net == "mlp":
            return th.tanh(heads["mu"])
        a_max, beta_sen, t_trs = self.pid_terms(heads)
        control_error = obs[CONTROL_ERROR_KEY].flatten(1).float()  # type: ignore[index]
        control_error_rate = obs[CONTROL_ERROR_RATE_KEY].flatten(1).float()  # type: ignore[index]
        shifted = not self.zero_centred
        return pid_action(
            control_error,
            control_error_rate,
            a_max,
            beta_sen,
            t_trs,
            self.error_to_action,
            action_zero=self.action_zero if shifted else None,
            range_pos=self.range_pos if shifted else None,
            range_neg=self.range_neg if shifted else None,
            rate_mask=None if self.full_rate else self.rate_mask,
        )

    def l_matrix(self, l_raw: th.Tensor) -> th.Tensor:
        """L(s), lower-triangular with a diagonal ≥ ``m_diag_min``; shape (batch, n) when diagonal, else (batch, n, n)."""
        if self.diagonal:
            return F.softplus(l_raw) + self.m_diag_min
        entries = th.where(self.l_diag_mask, F.softplus(l_raw) + self.m_diag_min, l_raw)
        return (entries @ self.l_scatter).view(-1, self.action_dim, self.action_dim)

    def m_from_l(self, l_mat: th.Tensor) -> th.Tensor:
        """M = −½ L Lᵀ, shape (batch, n, n)."""
        if self.diagonal:
            return th.diag_embed(-0.5 * l_mat**2)
        return -0.5 * l_mat @ l_mat.transpose(1, 2)

    def advantage(self, l_mat: th.Tensor, mu: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """(μ − a)ᵀ M (μ − a) = −½ ‖Lᵀ(μ − a)‖², shape (batch, 1)."""
        delta = mu - actions
        projected = l_mat * delta if self.diagonal else (l_mat.transpose(1, 2) @ delta.unsqueeze(-1)).squeeze(-1)
        return -0.5 * (projected**2).sum(dim=1, keepdim=True)

    def forward(self, obs: PyTorchObs, actions: th.Tensor, freeze_mu: bool = False) -> dict[str, th.Tensor]:
        """
        Every quantity of eq. 3 for a batch.

        :param obs: Observations
        :param actions: Actions in the normalised box, shape (batch, n_actions)
        :param freeze_mu: Detach μ, so that only M and V receive gradients (paper's pre-training)
        :return: dict with ``q`` (Q_i(s, a)) and ``value`` (V_i(s)), shape (batch, n_value_heads): one column per V
            head; ``mu``, ``l`` (the factor of M) and the raw ``heads``
        """
        heads = self.heads(obs)
        mu = self.mu_from_heads(obs, heads)
        if freeze_mu:
            mu = mu.detach()
        l_mat = self.l_matrix(heads["m"])
        value = self.values_from_heads(heads)
        q = self.advantage(l_mat, mu, actions.flatten(1)) + value  # eq. 3, for each V head
        return {"q": q, "value": value, "mu": mu, "l": l_mat, "heads": heads}

    def values_from_heads(self, heads: dict[str, th.Tensor]) -> th.Tensor:
        """V_i(s) of each V head, shape (batch, n_value_heads)."""
        if len(self.value_heads) == 1:
            return heads["value"]
        return th.cat([heads[name] for name in self.value_heads], dim=1)

    def mu_bound_penalty(self, heads: dict[str, th.Tensor]) -> th.Tensor | None:
        """
        Σ mean((x − clamp(x))²) over the μ heads, the excess beyond ``mu_preactivation_bound`` on each saturating side;
        ``None`` when every head is inside the bound (or the bound is disabled), so the TD loss is then the paper's.

        Far out on the flat side of sigmoid / softplus / tanh the gradient vanishes, and Adam's normalised steps keep
        pushing a head that the TD loss nudges consistently (e.g. toward a_max → 0, a zero action that then never
        recovers). The penalty is zero inside the bound, so it leaves the paper's update unchanged there.
        """
        bound = self.mu_preactivation_bound
        if bound is None:
            return None
        # Heads inside the bound would add exact zeros: skip their graph (a fifth of a gradient step otherwise).
        checks = [("mu", True)] if self.action_net == "mlp" else [("a_max", True), ("beta_sen", False), ("t_trs", False)]
        penalties = []
        for name, two_sided in checks:
            x = heads[name]
            low, high = th.aminmax(x.detach()) if two_sided else (x.detach().min(), None)
            if low.item() < -bound or (high is not None and high.item() > bound):
                penalties.append(F.mse_loss(x, x.clamp(-bound, bound) if two_sided else x.clamp(min=-bound)))
        if self.action_net == "pid" and self.t_trs_capped is not None:
            # A capped T_trs saturates a sigmoid on its upper side too.
            x = self.raw_t_trs(heads)[:, self.t_trs_capped]
            if x.numel() and x.detach().max().item() > bound:
                penalties.append(F.mse_loss(x, x.clamp(max=bound)))
        return sum(penalties) if penalties else None

    def state_values(self, obs: PyTorchObs) -> th.Tensor:
        """V_i(s) = max_a Q_i(s, a) of each V head, shape (batch, n_value_heads); evaluates the V networks alone."""
        return self.values_from_heads(self.heads(obs, self.value_heads))

    def state_value(self, obs: PyTorchObs) -> th.Tensor:
        """
        V(s) = max_a Q(s, a), shape (batch, 1); evaluates the V network(s) alone.

        With two V heads, min(V_1(s), V_2(s)): the value the TD target bootstraps from.
        """
        values = self.state_values(obs)
        return values if values.shape[1] == 1 else values.min(dim=1, keepdim=True).values

    @property
    def mu_heads(self) -> tuple[str, ...]:
        """The heads μ(s) is computed from: the MLP action network's, or the three PID networks'."""
        return ("mu",) if self.action_net == "mlp" else PID_HEADS

    def mu_alone(self, obs: PyTorchObs) -> th.Tensor:
        """μ(s) from the μ heads alone (with the other heads of a stacked network lying between them), for training."""
        return self.mu_from_heads(obs, self.heads(obs, self.mu_heads))

    def mu(self, obs: PyTorchObs) -> th.Tensor:
        """The greedy action μ(s) in the normalised box, shape (batch, n_actions)."""
        # Every head: at the batch sizes of acting, slicing out the μ heads costs more ops than M and V's arithmetic.
        return self.mu_from_heads(obs, self.heads(obs))

    def m_matrix(self, obs: PyTorchObs) -> th.Tensor:
        """M(s), negative definite, shape (batch, n_actions, n_actions)."""
        return self.m_from_l(self.l_matrix(self.heads(obs, ("m",))["m"]))

    def sub_network_parameters(self, name: str) -> list[th.Tensor]:
        """Views of the parameters of one head (``"m"``, ``"value"``, ``"mu"``, ``"a_max"``, ...), for inspection."""
        for names, net in zip(self.groups, self.head_nets, strict=True):
            if name in names:
                k = names.index(name)
                layers = net.layers(net.flat.detach())
                return [w[k] for w, _ in layers] + [b[k] for _, b in layers]
        raise KeyError(f"Unknown head {name!r}, expected one of {self.head_names}")


class QuadQPolicy(BasePolicy):
    """
    Policy of QuadQ: the quadratic Q-network, its target, and the greedy action μ(s).

    The inspection methods ``q_value``, ``state_value``, ``mu`` and ``m_matrix`` work in the normalised action box
    [-1, 1]ⁿ (``scale_action`` / ``unscale_action`` convert); ``predict`` returns μ(s) in the env's action space.

    :param observation_space: Observation space (Box or Dict)
    :param action_space: Action space (must be a Box)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: Hidden layers, one list for every sub-network or a dict with keys among ``"m"``, ``"value"``,
        ``"mu"`` (the MLP action network, and the default of each PID network) and ``"a_max"``, ``"beta_sen"``,
        ``"t_trs"``. Default ``[64, 64]`` (two hidden layers, paper Fig. 1).
    :param activation_fn: Activation function
    :param action_net: ``"pid"`` (paper §3.2), ``"mlp"`` (NAF) or ``"auto"``: ``"pid"`` when the observation is a Dict
        with ``"control_error"`` and ``"control_error_rate"``, ``"mlp"`` otherwise
    :param m_structure: ``"full"`` or ``"diagonal"`` M (identical when there is one action dimension)
    :param m_diag_min: Lower bound of the diagonal of L (M = −½ L Lᵀ)
    :param pid_t_trs_min: Lower bound of the PID transition time T_trs: one value for every control-error channel, or
        a list with one per channel. Eq. 6 gives a channel the gains 1/T_trs² and 1/T_trs, so a floor on one channel
        bounds both (the joint merge's lateral-speed channel: docs/results/README.md, "The joint merge's yaw PID")
    :param pid_error_to_action: (n_actions, n_errors) matrix mapping error channels to actions (see ``pid_action``)
    :param mu_preactivation_bound: Bound on the raw outputs of the μ heads, kept by a penalty added to the TD loss
        (see ``QuadraticQNetwork.mu_bound_penalty``); with 5, a_max stays in [0.007, 0.993] of the room in the box.
        ``None`` disables it (the paper has no such term)
    :param features_extractor_class: Features extractor; ``None`` picks ``CombinedExtractor`` for Dict observations
        and ``FlattenExtractor`` otherwise (as TD3's ``MlpPolicy``, an image given to it is normalised and flattened;
        ``CnnPolicy`` uses ``NatureCNN``)
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default (paper)
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
        (default for Adam: ``{"fused": True}``, the fastest kernel for these small networks)
    :param share_features_extractor: Whether the μ heads share the features extractor of the M and V heads (one
        network trained by one loss, as DQN, so shared by default). With a trainable extractor (a CNN), ``False``
        gives μ its own, so that pre-training really leaves μ(s) unchanged: a shared one keeps learning for M and V
        and moves the features μ reads
    :param twin_value: Two V heads V_1, V_2 sharing μ and M (Q_i = (μ − a)ᵀ M (μ − a) + V_i), each trained on the TD
        loss, with the TD target bootstrapping from min(V_1'(s'), V_2'(s')) of the target network: clipped double
        Q-learning (TD3), against the overestimation of a max over noisy values. ``False`` (default): one V head, the
        paper's network. A policy argument, as TD3's and SAC's ``n_critics``: it sets the networks, and the algorithm
        reads the minimum from ``state_value``. ``state_value`` and ``q_value`` are then the minima over the heads
        (``q_net.state_values`` gives each head's V); ``predict`` is μ(s) either way
    :param pid_rate_mask: Per control-error channel, 1 keeps eq. 6's derivative term f'(Δs) / T_trs, 0 drops it;
        ``None`` (default): all keep it, the paper's μ. For a channel whose rate holds the ego's own last action (the
        ramp merge's speed error, whose rate is the slot's acceleration minus the ego's last one), the term feeds that
        action back with gain ~ a_max β_sen / T_trs per step: above 1, a period-2 oscillation. Dropping it alone
        does not stop that on the merge (the heads learn the feedback from their inputs); with ``excluded_features``
        it does (docs/results/README.md)
    :param excluded_features: Entries of the Dict observation that no head (M, V, μ) reads, ``{key: [flat indices]}``,
        e.g. ``{"observation": [1], "control_error_rate": [1]}``: the merge's copies of the ego's last acceleration.
        Only with the default ``CombinedExtractor`` on float32 Boxes. ``None`` (default): every entry is read
    :param pid_t_trs_groups: Per control-error channel, which T_trs it uses, e.g. ``[0, 0, 1, 2]``: the joint merge's
        two lateral channels share one T_trs, so eq. 6 weighs the offset and the lateral speed error with the same
        transition time (the paper's eq. 6 has one T_trs per action). ``None`` (default): one T_trs per channel
    :param pid_a_max_min: Lower bound of a_max, the saturated action as a fraction of the room in the box: one value
        for every action dimension, or a list with one per dimension, in [0, 1); a_max = a_min + (1 − a_min) σ(x).
        The TD loss can drive a_max towards 0, leaving μ no authority on that axis (the joint merge's yaw: a_max 0.13,
        docs/results/README.md). 0 (default): a_max = σ(x), the paper's
    :param pid_t_trs_max: Upper bound of T_trs: one value for every control-error channel, or a list with one per
        channel (``None`` for an unbounded one), each above its ``pid_t_trs_min``; a capped channel has
        T_trs = T_min + (T_max − T_min) σ(x). A large T_trs makes eq. 6's gains 1/T_trs² and 1/T_trs vanish (the joint
        merge's lateral channels at 3.5-15.5 s). ``None`` (default): T_trs = T_min + softplus(x), unbounded
    """

    q_net: QuadraticQNetwork
    q_net_target: QuadraticQNetwork

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        action_net: str = "auto",
        m_structure: str = "full",
        m_diag_min: float = 1e-3,
        pid_t_trs_min: float | list[float] = 0.1,
        pid_error_to_action: list[list[float]] | None = None,
        mu_preactivation_bound: float | None = 5.0,
        features_extractor_class: type[BaseFeaturesExtractor] | None = None,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        twin_value: bool = False,
        pid_rate_mask: list[float] | None = None,
        excluded_features: dict[str, list[int]] | None = None,
        pid_t_trs_groups: list[int] | None = None,
        pid_a_max_min: float | list[float] = 0.0,
        pid_t_trs_max: float | list[float | None] | None = None,
    ) -> None:
        if not isinstance(action_space, spaces.Box):
            raise UnsupportedActionSpaceError(action_space)
        if features_extractor_class is None:
            features_extractor_class = CombinedExtractor if isinstance(observation_space, spaces.Dict) else FlattenExtractor
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            # The fused Adam kernel: on the CPU several times faster than the default for these small networks.
            optimizer_kwargs = {"fused": True}
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=normalize_images,
        )
        self.action_net = self._resolve_action_net(action_net, observation_space)
        if m_structure not in M_STRUCTURES:
            raise ValueError(f"m_structure must be one of {M_STRUCTURES}, got {m_structure!r}")
        if not m_diag_min > 0:
            raise ValueError(f"m_diag_min must be > 0 (M must stay negative definite), got {m_diag_min}")
        t_trs_min = np.asarray(pid_t_trs_min, dtype=float)
        if t_trs_min.ndim > 1 or t_trs_min.size == 0 or not (np.isfinite(t_trs_min) & (t_trs_min > 0)).all():
            raise ValueError(f"pid_t_trs_min must be > 0 and finite, one value or one per control-error channel, "
                             f"got {pid_t_trs_min!r}")  # fmt: skip
        pid_options = {
            "pid_rate_mask": pid_rate_mask,
            "pid_t_trs_groups": pid_t_trs_groups,
            "pid_a_max_min": None if all(_is_number(v) and v == 0 for v in _as_list(pid_a_max_min)) else pid_a_max_min,
            "pid_t_trs_max": pid_t_trs_max,
        }
        for name, option in pid_options.items():
            if option is not None and self.action_net != "pid":
                raise ValueError(f"{name} is an option of the PID action network, not of action_net={self.action_net!r}")
        if mu_preactivation_bound is not None and not mu_preactivation_bound > 0:
            raise ValueError(f"mu_preactivation_bound must be > 0 or None, got {mu_preactivation_bound}")
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.share_features_extractor = share_features_extractor
        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "net_arch": self._resolve_net_arch(net_arch),
            "activation_fn": activation_fn,
            "action_net": self.action_net,
            "m_structure": m_structure,
            "m_diag_min": m_diag_min,
            "pid_t_trs_min": pid_t_trs_min,
            "pid_error_to_action": pid_error_to_action,
            "mu_preactivation_bound": mu_preactivation_bound,
            "normalize_images": normalize_images,
            "twin_value": bool(twin_value),
            "pid_rate_mask": pid_rate_mask,
            "excluded_features": excluded_features,
            "pid_t_trs_groups": pid_t_trs_groups,
            "pid_a_max_min": pid_a_max_min,
            "pid_t_trs_max": pid_t_trs_max,
        }
        self._build(lr_schedule)

    @staticmethod
    def _resolve_action_net(action_net: str, observation_space: spaces.Space) -> str:
        if action_net not in ACTION_NETS:
            raise ValueError(f"action_net must be one of {ACTION_NETS}, got {action_net!r}")
        if action_net == "auto":
            return "pid" if has_control_error(observation_space) else "mlp"
        if action_net == "pid" and not has_control_error(observation_space):
            raise ValueError(
                f'action_net="pid" needs a Dict observation space with the keys "{CONTROL_ERROR_KEY}" and '
                f'"{CONTROL_ERROR_RATE_KEY}" (the Δs and f\'(Δs) of paper eq. 6); got {observation_space}. '
                'Use action_net="mlp" for other observations.'
            )
        return action_net

    def _resolve_net_arch(self, net_arch: list[int] | dict[str, list[int]] | None) -> dict[str, list[int]]:
        heads = ("m", "value", "mu", *PID_HEADS)
        if net_arch is None:
            net_arch = [64, 64]
        if isinstance(net_arch, list | tuple):
            _check_layers("net_arch", net_arch)
            return {name: list(net_arch) for name in heads}
        if not isinstance(net_arch, dict):
            raise TypeError(f"net_arch must be a list of layer sizes or a dict of them, got {type(net_arch).__name__}")
        unknown = set(net_arch) - set(heads)
        if unknown:
            raise ValueError(f"Unknown net_arch keys {sorted(unknown)}; allowed: {list(heads)}")
        for name, layers in net_arch.items():
            _check_layers(f"net_arch[{name!r}]", layers)
        default = list(net_arch.get("mu", [64, 64]))
        resolved = {name: list(net_arch.get(name, [64, 64])) for name in ("m", "value", "mu")}
        resolved.update({name: list(net_arch.get(name, default)) for name in PID_HEADS})
        return resolved

    def _build(self, lr_schedule: Schedule) -> None:
        self.q_net = self.make_q_net()
        self.q_net_target = self.make_q_net()
        self.q_net_target.load_state_dict(self.q_net.state_dict())
        self.q_net_target.set_training_mode(False)
        modules = list(self.q_net.modules())
        self._plain_train_modules = modules if all(type(m).train is nn.Module.train for m in modules) else None
        extractors = [self.q_net.features_extractor, self.q_net.mu_features_extractor]
        self.flat_observations = all(e is None or getattr(e, "flattens_dict", False) for e in extractors)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            self.q_net.parameters(),
            lr=lr_schedule(1),
            **self.optimizer_kwargs,
        )

    def make_q_net(self) -> QuadraticQNetwork:
        # Make sure we always have separate networks for features extractors etc
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        if not self.share_features_extractor:
            net_args["mu_features_extractor"] = self.make_features_extractor()
        return QuadraticQNetwork(**net_args).to(self.device)

    @property
    def device(self) -> th.device:
        # One parameter's device: SB3's property walks every module, at every predict (15 us of 100).
        q_net = getattr(self, "q_net", None)
        return super().device if q_net is None else q_net.head_nets[0].flat.device

    def make_features_extractor(self) -> BaseFeaturesExtractor:
        extractor = super().make_features_extractor()
        # Marks an extractor whose features are the keys flattened and concatenated (what FlatDictObs holds).
        extractor.flattens_dict = (
            type(extractor) is CombinedExtractor
            and flattens_to_one_array(self.observation_space)
            and all(type(sub) is nn.Flatten for sub in extractor.extractors.values())
        )
        return extractor

    def forward(self, obs: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # The policy is the greedy action μ(s) either way: exploration is the action noise added by the algorithm.
        return self.q_net.mu(observation)

    def obs_to_tensor(self, observation: np.ndarray | dict[str, np.ndarray]) -> tuple[PyTorchObs, bool]:
        """As SB3's; a non-finite observation raises ``ValueError`` naming its key (the env raises on a NaN action)."""
        if not (isinstance(observation, dict) and self.flat_observations):
            check_finite(observation)
            return super().obs_to_tensor(observation)
        # One concatenation instead of SB3's deep copy and one tensor per key: the same float32 values, 3x faster.
        columns, vectorized = [], False
        for key, space in self.observation_space.spaces.items():  # type: ignore[attr-defined]
            value = np.asarray(observation[key])
            vectorized = vectorized or is_vectorized_observation(value, space)
            columns.append(value.reshape(-1, math.prod(space.shape)))
        flat = np.concatenate(columns, axis=1, dtype=np.float32)
        if not np.isfinite(flat).all():  # one check for every key
            check_finite(observation)
        if self._obs_shapes is None:
            self._obs_shapes = get_obs_shape(self.observation_space)
        return FlatDictObs.from_flat(th.as_tensor(flat, device=self.device), self._obs_shapes), vectorized  # type: ignore[arg-type]

    _obs_shapes: dict[str, tuple[int, ...]] | None = None

    def _as_obs_tensor(self, obs: PyTorchObs | np.ndarray | dict[str, np.ndarray]) -> PyTorchObs:
        if isinstance(obs, th.Tensor) or (isinstance(obs, dict) and all(isinstance(v, th.Tensor) for v in obs.values())):
            return obs
        return self.obs_to_tensor(obs)[0]  # type: ignore[arg-type]

    def q_value(self, obs: PyTorchObs | np.ndarray, actions: th.Tensor | np.ndarray) -> th.Tensor:
        """
        Q(s, a) of eq. 3, shape (batch, 1); with ``twin_value`` min(Q_1(s, a), Q_2(s, a)), so that
        ``q_value(s, μ(s)) = state_value(s)``.

        :param obs: Observations (tensors, or numpy as returned by the env)
        :param actions: Actions in the normalised box [-1, 1], shape (batch, n_actions)
        """
        actions = th.as_tensor(actions, dtype=th.float32, device=self.device).reshape(-1, self.q_net.action_dim)
        q = self.q_net(self._as_obs_tensor(obs), actions)["q"]
        return q if q.shape[1] == 1 else q.min(dim=1, keepdim=True).values

    def state_value(self, obs: PyTorchObs | np.ndarray) -> th.Tensor:
        """V(s) = max_a Q(s, a), shape (batch, 1); with ``twin_value`` min(V_1(s), V_2(s)), the TD target's value."""
        return self.q_net.state_value(self._as_obs_tensor(obs))

    def mu(self, obs: PyTorchObs | np.ndarray) -> th.Tensor:
        """The greedy action μ(s) in the normalised box [-1, 1], shape (batch, n_actions)."""
        return self.q_net.mu(self._as_obs_tensor(obs))

    def m_matrix(self, obs: PyTorchObs | np.ndarray) -> th.Tensor:
        """M(s), negative definite, shape (batch, n_actions, n_actions)."""
        return self.q_net.m_matrix(self._as_obs_tensor(obs))

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in either training or evaluation mode.

        :param mode: if true, set to training mode, else set to evaluation mode
        """
        if mode == self.training == self.q_net.training:
            return
        # SB3 switches the mode at every predict and every train call: setting the flags of a cached list of the
        # modules is what nn.Module.train does, without its recursive walk (0.03 ms a call).
        if self._plain_train_modules is None:
            self.q_net.set_training_mode(mode)
        else:
            for module in self._plain_train_modules:
                module.__dict__["training"] = mode  # a plain attribute: what nn.Module.__setattr__ would store
        self.training = mode

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                action_net=self.action_net,
                m_structure=self.net_args["m_structure"],
                m_diag_min=self.net_args["m_diag_min"],
                pid_t_trs_min=self.net_args["pid_t_trs_min"],
                pid_error_to_action=self.net_args["pid_error_to_action"],
                mu_preactivation_bound=self.net_args["mu_preactivation_bound"],
                lr_schedule=self._dummy_schedule,  # dummy lr schedule, not needed for loading policy alone
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                share_features_extractor=self.share_features_extractor,
                twin_value=self.net_args["twin_value"],
                pid_rate_mask=self.net_args["pid_rate_mask"],
                excluded_features=self.net_args["excluded_features"],
                pid_t_trs_groups=self.net_args["pid_t_trs_groups"],
                pid_a_max_min=self.net_args["pid_a_max_min"],
                pid_t_trs_max=self.net_args["pid_t_trs_max"],
            )
        )
        return data


# QuadQPolicy already picks CombinedExtractor for Dict observations and FlattenExtractor otherwise.
MlpPolicy = QuadQPolicy
MultiInputPolicy = QuadQPolicy


class CnnPolicy(QuadQPolicy):
    """
    QuadQPolicy for image observations: ``NatureCNN`` features for the M, V and μ heads.

    As for TD3's ``CnnPolicy``, a channel-last image is transposed by ``VecTransposeImage`` and a uint8 one divided
    by 255 (``normalize_images``). The heads keep the paper's ``net_arch=[64, 64]``.

    :param observation_space: Observation space (an image Box)
    :param action_space: Action space (must be a Box)
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: Hidden layers of the heads (see ``QuadQPolicy``)
    :param activation_fn: Activation function
    :param action_net: ``"mlp"`` or ``"auto"`` (the PID network needs a Dict observation: use ``MultiInputPolicy``)
    :param m_structure: ``"full"`` or ``"diagonal"`` M
    :param m_diag_min: Lower bound of the diagonal of L (M = −½ L Lᵀ)
    :param pid_t_trs_min: Lower bound of the PID transition time T_trs
    :param pid_error_to_action: (n_actions, n_errors) matrix mapping error channels to actions
    :param mu_preactivation_bound: Bound on the raw outputs of the μ heads (``None`` disables the penalty)
    :param features_extractor_class: Features extractor, ``NatureCNN`` by default
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default (paper)
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param share_features_extractor: Whether the μ heads share the CNN of the M and V heads
    :param twin_value: Two V heads, the TD target bootstrapping from their minimum (see ``QuadQPolicy``)
    :param pid_rate_mask: Per control-error channel, whether eq. 6's derivative term is kept (see ``QuadQPolicy``)
    :param excluded_features: Entries of a Dict observation that no head reads (see ``QuadQPolicy``)
    :param pid_t_trs_groups: Per control-error channel, which T_trs it uses (see ``QuadQPolicy``)
    :param pid_a_max_min: Lower bound of a_max, per action dimension (see ``QuadQPolicy``)
    :param pid_t_trs_max: Upper bound of T_trs, per control-error channel (see ``QuadQPolicy``)
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        action_net: str = "auto",
        m_structure: str = "full",
        m_diag_min: float = 1e-3,
        pid_t_trs_min: float | list[float] = 0.1,
        pid_error_to_action: list[list[float]] | None = None,
        mu_preactivation_bound: float | None = 5.0,
        features_extractor_class: type[BaseFeaturesExtractor] | None = NatureCNN,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        share_features_extractor: bool = True,
        twin_value: bool = False,
        pid_rate_mask: list[float] | None = None,
        excluded_features: dict[str, list[int]] | None = None,
        pid_t_trs_groups: list[int] | None = None,
        pid_a_max_min: float | list[float] = 0.0,
        pid_t_trs_max: float | list[float | None] | None = None,
    ) -> None:
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch,
            activation_fn,
            action_net,
            m_structure,
            m_diag_min,
            pid_t_trs_min,
            pid_error_to_action,
            mu_preactivation_bound,
            features_extractor_class,
            features_extractor_kwargs,
            normalize_images,
            optimizer_class,
            optimizer_kwargs,
            share_features_extractor,
            twin_value,
            pid_rate_mask,
            excluded_features,
            pid_t_trs_groups,
            pid_a_max_min,
            pid_t_trs_max,
        )
