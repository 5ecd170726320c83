"""The multi-step objective: recursive state similarity metrics, paper eqs. 2-4."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import TensorSpec

from torchrl_simmetric.objectives._inputs import (
    action_indices,
    batch_shape,
    key_str,
    read,
    spec_encoding,
)
from torchrl_simmetric.objectives.common import TransitionLoss

__all__ = ["FrozenModule", "RecursiveMetricLoss", "reduce_actions", "TARGETS"]

ActionReduction = Callable[[torch.Tensor], torch.Tensor]

#: How the future term W of eq. 2 is estimated (``targets=``).
TARGETS = ("latent_model", "successors", "same_action", "coupled_walk")
_REDUCTIONS = ("mean", "max")
_PAIRS = ("all", "permutation")
_DISTANCE_LOSSES = ("mse", "smooth_l1", "relative", "log")
_TRANSITIONS = ("deterministic", "gaussian")
_BASE_SCALES = ("none", "batch_mean")


def reduce_actions(per_action: torch.Tensor, reduction: str | ActionReduction) -> torch.Tensor:
    """The action reduction Phi of eq. 2 over the last dimension (one entry per action)."""
    if reduction == "mean":  # the paper's choice: the uniform policy's expectation
        return per_action.mean(-1)
    if reduction == "max":  # bisimulation's worst case
        return per_action.amax(-1)
    return reduction(per_action)


def _check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}.")


def _resolve_actions(num_actions: int | None, action_spec: TensorSpec | None) -> tuple[int, str | None]:
    """``num_actions`` (given, or read from ``action_spec``) and the spec's action encoding."""
    action_encoding, spec_actions = spec_encoding(action_spec) if action_spec is not None else (None, None)
    if num_actions is None:
        num_actions = spec_actions
    if num_actions is None:
        raise ValueError("num_actions is required (or an action_spec that gives it).")
    if not isinstance(num_actions, int) or num_actions < 1:
        raise ValueError(f"num_actions must be a positive int, got {num_actions!r}.")
    if spec_actions is not None and spec_actions != num_actions:
        raise ValueError(f"num_actions={num_actions} but action_spec has {spec_actions} actions: pass one of them.")
    return num_actions, action_encoding


def _check_sources(encoder: nn.Module, base_encoder: nn.Module | None, base_distance) -> None:
    """Exactly one source of C, and psi built for phi's observations."""
    if (base_encoder is None) == (base_distance is None):
        raise ValueError(
            "pass exactly one of base_encoder (C = l1 distance of a frozen encoder, the paper) "
            "or base_distance (a callable returning C for the batch)."
        )
    base_shape = getattr(base_encoder, "observation_shape", None)
    shape = getattr(encoder, "observation_shape", None)
    if base_shape is not None and shape is not None and tuple(base_shape) != tuple(shape):
        raise ValueError(
            f"the base encoder was built for observations of shape {tuple(base_shape)} but the encoder "
            f"for {tuple(shape)}: train psi on the same env (and image size) as phi."
        )


def _check_numbers(gamma: float, relative_floor: float, partners: Mapping | None, partner_rows: int | None) -> None:
    if not 0.0 < float(gamma) < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma!r} (the paper uses 0.75).")
    if not float(relative_floor) > 0:
        raise ValueError(f"relative_floor must be > 0, got {relative_floor!r}.")
    for name, weight in dict(partners or {}).items():
        if not isinstance(name, str) or not name.isidentifier() or not float(weight) >= 0:
            raise ValueError(f"partners must map names (identifiers) to weights >= 0, got {name!r}: {weight!r}.")
    if partner_rows is not None and (
        isinstance(partner_rows, bool) or int(partner_rows) != partner_rows or partner_rows < 1
    ):
        raise ValueError(f"partner_rows must be a positive int or None (all samples), got {partner_rows!r}.")


def _check_combinations(targets: str, forward_model, transition: str, action_reduction, base_distance, partners: bool):
    """The options that only go together (each alone is checked by ``_check_choice``)."""
    if targets == "latent_model" and forward_model is None:
        raise ValueError("targets='latent_model' needs a forward_model (the latent P of eq. 4).")
    if targets != "latent_model" and forward_model is not None:
        raise ValueError(
            f"targets={targets!r} uses no forward model: pass forward_model=None (only "
            "targets='latent_model' learns one)."
        )
    if transition == "gaussian" and targets != "latent_model":
        raise ValueError("transition='gaussian' is a property of the latent model: use targets='latent_model'.")
    if targets == "coupled_walk" and action_reduction != "mean":
        raise ValueError(
            "targets='coupled_walk' samples the uniform policy's walks, which is eq. 2 with "
            "action_reduction='mean' only; use targets='successors' for other reductions."
        )
    if base_distance is not None and (targets == "coupled_walk" or partners):
        raise ValueError(
            "a base_distance callable gives C for the batch's own pairs only; coupled_walk "
            "targets and partners need C of other states: pass base_encoder instead."
        )


class FrozenModule(nn.Module):
    """A module called without gradient, whose wrapped module is never trained or saved
    through it: the base encoder psi of :class:`RecursiveMetricLoss`.

    The wrapped module is not registered: its parameters are not in ``parameters()`` (no
    optimiser over the loss reaches them), their ``requires_grad`` flags and the module's
    train/eval mode are left as its owner set them, and its weights are in ``state_dict()``
    only with ``save=True`` (under this module's prefix, with the wrapped module's own keys;
    ``load_state_dict`` then writes them back into it). Device and dtype moves (``loss.to``)
    reach it, as they reach every network of a TorchRL loss.
    """

    def __init__(self, module: nn.Module, *, save: bool = False):
        super().__init__()
        self.__dict__["module"] = module  # bypasses nn.Module registration
        self.save = bool(save)

    def forward(self, *args, **kwargs):
        with torch.no_grad():
            return self.module(*args, **kwargs)

    def _apply(self, fn, *args, **kwargs):
        self.module._apply(fn, *args, **kwargs)
        return super()._apply(fn, *args, **kwargs)

    def _save_to_state_dict(self, destination, prefix, keep_vars):
        if self.save:
            for key, value in self.module.state_dict(keep_vars=keep_vars).items():
                destination[prefix + key] = value

    def _load_from_state_dict(
        self, state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys, error_msgs
    ):
        if not self.save:
            return  # not part of the loss's state (older checkpoints held it: ignored)
        entries = {key[len(prefix) :]: value for key, value in state_dict.items() if key.startswith(prefix)}
        result = self.module.load_state_dict(entries, strict=False)
        missing_keys.extend(prefix + key for key in result.missing_keys)
        unexpected_keys.extend(prefix + key for key in result.unexpected_keys)

    def extra_repr(self) -> str:
        return f"module={type(self.module).__name__}, save={self.save}"


@dataclass
class _Future:
    """What the target needs of one set of states (no gradient): the base latents psi(x) at
    the start (and along a coupled walk), and the next latents per action."""

    base: torch.Tensor | None  # [N, Dpsi]
    next: torch.Tensor | None = None  # [A', N, D]: per action (A' = 1 for same_action)
    next_std: torch.Tensor | None = None  # [A, N, D]: gaussian transition
    walk_base: torch.Tensor | None = None  # [n - 1, N, Dpsi]: psi at walk steps 1 .. n-1
    walk_end: torch.Tensor | None = None  # [N, D]: phi_bar at walk step n
    action: torch.Tensor | None = None  # [N]: same_action

    def head(self, rows: int) -> _Future:
        """The same for the first ``rows`` states only."""

        def cut(t, dim):
            return None if t is None else t.narrow(dim, 0, rows)

        return _Future(
            base=cut(self.base, 0),
            next=cut(self.next, 1),
            next_std=cut(self.next_std, 1),
            walk_base=cut(self.walk_base, 1),
            walk_end=cut(self.walk_end, 0),
            action=cut(self.action, 0),
        )


class RecursiveMetricLoss(TransitionLoss):
    """Learn an encoder phi whose latent l1 distances follow a recursive state similarity
    metric (paper Sec. 4.1-4.2, Algorithm 1).

    For every pair (x, y) of a batch the target is (eq. 4)

        d_hat(x, y) = Phi_a [ (1 - gamma) C(x, y, a) + gamma W_a(x, y) ]

    computed without gradient, ``C`` the base distance (by default the l1 distance of a frozen
    base encoder psi, eq. 5) and ``Phi`` the action reduction. ``targets`` chooses how the
    future term ``W_a`` is estimated, phi_bar being the target encoder:

    * ``"latent_model"`` (the paper, eq. 4): ``W_a = ||P(phi_bar(x), a) - P(phi_bar(y), a)||_1``
      with a latent forward model ``P`` trained beside phi (``loss_forward``); or the
      closed-form W2 between diagonal Gaussians for ``transition="gaussian"``.
    * ``"successors"``: the batch carries the true next observation of every action,
      ``("successors", "observation")`` ``[B, A, ...]``, and ``W_a = ||phi_bar(x'_a) -
      phi_bar(y'_a)||_1``: eq. 2 for deterministic dynamics, with no model to learn.
    * ``"same_action"``: only pairs whose stored actions are equal are trained, with ``W =
      ||phi_bar(x') - phi_bar(y')||_1`` from the data's own next observations. No reduction
      is applied: the pair's action is the data's, so the fixed point is the metric whose Phi
      weighs action ``a`` by ``pi(a|x) pi(a|y)``, the behaviour policy's chance that both
      states took it. Under epsilon-greedy expert data this is not the paper's uniform mean:
      it over-weighs the actions experts agree on (unbiased only for uniform data, epsilon 1).
    * ``"coupled_walk"``: the batch carries ``("walk", "observation")`` ``[B, n, ...]``, each
      state moved for ``n`` steps by one random action sequence shared by the whole batch, and
      ``d_hat = (1 - gamma) sum_{t<n} gamma^t C(x_t, y_t) + gamma^n ||phi_bar(x_n) -
      phi_bar(y_n)||_1``. Unrolling eq. 2 (mean reduction, deterministic dynamics) gives
      ``d(x, y) = (1 - gamma) sum_t gamma^t E[C(x_t, y_t)]`` over coupled uniformly random
      action sequences, so this is an unbiased sample of the fixed point's target whose
      bootstrapped share is only ``gamma^n``; the squared error's minimiser is its mean.
      Only for ``action_reduction="mean"`` and an encoder ``C``. When the batch also holds
      the walks' actions, ``("walk", "action")`` ``[B, n]``, several sequences may share a
      batch (less noise per step): only pairs walked by the same sequence are trained.

    Extra pairs (``partners``): for each name, the batch carries one partner state per sample
    under ``("partners", name)`` (a sub-tensordict laid out like the batch: ``"observation"``
    and, as the target needs, ``("successors", "observation")``, ``("next", "observation")``
    for ``same_action``, ``("walk", "observation")``), e.g. the same state with one more
    obstacle, or with the agent one cell away. Each pair ``(x_i, partner_i)`` is trained
    towards its own exact target in a term ``loss_<name>_pairs = weight * mean error``. Every
    pair keeps the target eq. 2 gives it, so the fixed point is unchanged; what changes is how
    much the fit weighs these small distances against the ~B^2 random pairs.

    The error (``distance_loss``): ``"mse"`` (paper eq. 3), ``"smooth_l1"`` (the released
    code), ``"relative"`` (``((l - t) / (t + e))^2``) or ``"log"`` (``(log(l + e) - log(t +
    e))^2``), ``e = relative_floor * mean target``. All are zero exactly when ``l = t``, so with
    deterministic targets (``latent_model``, ``successors``, ``same_action``) the fixed point
    stays the metric; with the sampled ``coupled_walk`` targets the relative and log errors
    are minimised below the mean target (a bias towards the smaller samples).

    Batch dims: the batch may have any leading shape ``[*B]`` (its ``batch_size``: a replay
    buffer's ``[B]``, a collector's ``[T, B]``). It is flattened row-major into ``N = prod(B)``
    samples, as ``tensordict.reshape(-1)`` would, sub-tensordicts included (successors ``[*B,
    A, ...]``, walks ``[*B, n, ...]``, partners ``[*B, ...]``), and the pairs are taken over all
    ``N`` samples: the loss equals that of the flattened batch. Below, ``B`` is that ``N``.

    Actions (read by ``latent_model`` and ``same_action`` only): an integer index ``[*B]`` or
    ``[*B, 1]`` (TorchRL's ``Categorical``) or a one-hot ``[*B, num_actions]``, bool or numeric
    (``OneHot``, e.g. a ``GymEnv``'s default), decoded to the int64 index the forward model
    gets. ``action_spec`` states the encoding; without it the shape and dtype decide and a
    one-hot is checked to be one (a host sync per call). Float indices, continuous actions and
    several sub-actions per transition (``MultiCategorical`` / ``MultiOneHot``) are refused with
    a ``ValueError`` saying what to do (a joint action, or ``ActionDiscretizer``).

    Optimise ``loss.encoder_network_params`` with ``loss_metric`` (+ pair terms) and
    ``loss.forward_model.parameters()`` with ``loss_forward`` (summing the terms and using one
    optimiser over ``loss.parameters()`` is equivalent, as their gradients do not overlap).
    The target encoder phi_bar is a TorchRL target parameter set: ``SoftUpdate(loss, tau)`` is
    the exponential moving average of Algorithm 1.

    The base encoder psi is used, never changed: it is held by ``loss.base_encoder`` (a
    :class:`FrozenModule`; the module passed in is ``loss.base_encoder.module``), called under
    ``torch.no_grad()``, and kept out of ``parameters()``. Its ``requires_grad`` flags and
    train/eval mode stay as you set them (call ``psi.eval()`` yourself if it has dropout or
    batch norm); its weights are read live, so psi may be trained before or after the loss is
    built; ``loss.to(...)`` moves it with the other networks. Whether its weights are in the
    loss's ``state_dict`` is ``save_base_encoder``'s choice.

    Args:
        encoder: ``observation [B, ...] -> z [B, D]`` (phi).
        forward_model: ``(z [B, D], action int64 [B]) -> z' [B, D]``, or ``(mean, std)`` for
            ``transition="gaussian"``; needed by ``targets="latent_model"`` only (pass
            ``None`` otherwise).

    Keyword Args:
        base_encoder: frozen encoder psi; ``C(x, y) = ||psi(x) - psi(y)||_1`` (the paper).
        base_distance: instead of ``base_encoder``, any ``C``: a callable taking the
            (flattened) batch tensordict and returning ``[B, B]`` or, action-dependent,
            ``[B, B, num_actions]`` (all-pairs targets without partners, not ``coupled_walk``).
        num_actions: size of the discrete action space; may be left out when
            ``action_spec`` gives it.
        gamma: discount of eq. 2 (paper: 0.75).
        targets: one of :data:`TARGETS` (above; the paper: ``"latent_model"``).
        action_reduction: ``"mean"`` (paper), ``"max"`` (bisimulation-style), or a callable
            mapping per-action distances ``[..., num_actions]`` to ``[...]``, e.g. a
            policy-weighted mean ``lambda d: (d * weights).sum(-1)``.
        pairs: ``"all"`` (paper: every ordered pair of the batch, ``i == j`` included) or
            ``"permutation"`` (DBC-style: B pairs ``(i, perm(i))``).
        distance_loss: ``"mse"``, ``"smooth_l1"``, ``"relative"`` or ``"log"`` (above).
        relative_floor: ``e`` of the relative and log errors, in units of the mean target.
        transition: ``"deterministic"`` (paper) or ``"gaussian"`` (``latent_model`` only).
        base_scale: ``"none"`` (paper) or ``"batch_mean"``: divide ``C`` by its mean over the
            batch's pairs, a scale-free target that keeps the metric's magnitude near 1
            whatever psi's scale (partner pairs use the same divisor).
        partners: ``{name: weight}`` of the extra pair terms (above).
        partner_rows: train the pair terms on the partners of the first ``partner_rows``
            samples only (``None``: all of them). The samples of a replay-buffer batch are
            drawn at random, so these are a random subset; each partner costs one more
            encoder pass with gradient and, for ``successors`` / ``coupled_walk``, its own
            successors or walk under the target encoder, so fewer rows make a step cheaper.
        partner_loss: the error of the pair terms, one of ``distance_loss``'s (``None``: the
            same as ``distance_loss``), e.g. ``"log"`` beside an ``"mse"`` all-pairs term, so
            that a pair's relative miss counts whatever its distance's size.
        action_spec: the env's action spec (TorchRL ``Categorical`` or ``OneHot``, or a
            ``Composite`` holding ``"action"``); optional, see Actions above.
        save_base_encoder: put psi's weights in ``state_dict()`` (under ``base_encoder.``,
            with psi's own keys), so that ``load_state_dict`` restores them into psi. Default
            ``False``: a checkpoint of the loss holds phi, phi_bar and P only, psi being saved
            where it was trained (``pretrain`` writes ``single_step_encoder.pt``); the
            ``base_encoder.*`` entries of older checkpoints are then ignored on loading.

    Returns (``forward``):
        ``"loss_metric"``, ``"loss_forward"`` (``latent_model``), ``"loss_<name>_pairs"`` per
        partner, and detached diagnostics ``"target_distance"`` (mean d_hat),
        ``"latent_distance"`` (mean ``||phi(x) - phi(y)||_1``), ``"<name>_target_distance"``,
        ``"<name>_latent_distance"``; the keys are :attr:`out_keys`. A missing input raises a
        ``KeyError`` naming the key and the ``set_keys(...)`` that points the loss elsewhere.

    Examples:
        >>> from torch import nn
        >>> from torchrl.data import OneHot
        >>> from torchrl_simmetric.modules import ForwardModel
        >>> psi, phi = nn.Linear(5, 4), nn.Linear(5, 8)
        >>> loss = RecursiveMetricLoss(phi, ForwardModel(8, 3), base_encoder=psi, action_spec=OneHot(3))
        >>> td = TensorDict({"observation": torch.randn(4, 6, 5),  # a collector's [T, B]
        ...                  "action": torch.nn.functional.one_hot(torch.randint(3, (4, 6)), 3),
        ...                  ("next", "observation"): torch.randn(4, 6, 5)}, [4, 6])
        >>> sorted(loss(td).keys()) == sorted(loss.out_keys)
        True
        >>> psi.weight.requires_grad, any(p is psi.weight for p in loss.parameters())
        (True, False)
    """

    @dataclass
    class _AcceptedKeys(TransitionLoss._AcceptedKeys):
        """Tensordict keys the loss reads; change them with :meth:`set_keys`."""

        successors: NestedKey = ("successors", "observation")
        walk: NestedKey = ("walk", "observation")
        walk_action: NestedKey = ("walk", "action")
        partners: NestedKey = "partners"

    default_keys = _AcceptedKeys

    encoder_network: nn.Module
    encoder_network_params: TensorDictParams
    target_encoder_network_params: TensorDictParams

    def __init__(  # noqa: PLR0913 (the constructor of a configurable loss)
        self,
        encoder: nn.Module,
        forward_model: nn.Module | None = None,
        *,
        base_encoder: nn.Module | None = None,
        base_distance: Callable[[TensorDictBase], torch.Tensor] | None = None,
        num_actions: int | None = None,
        gamma: float = 0.75,
        targets: str = "latent_model",
        action_reduction: str | ActionReduction = "mean",
        pairs: str = "all",
        distance_loss: str = "mse",
        relative_floor: float = 1e-3,
        transition: str = "deterministic",
        base_scale: str = "none",
        partners: Mapping[str, float] | None = None,
        partner_rows: int | None = None,
        partner_loss: str | None = None,
        action_spec: TensorSpec | None = None,
        save_base_encoder: bool = False,
    ):
        super().__init__()
        num_actions, action_encoding = _resolve_actions(num_actions, action_spec)
        _check_sources(encoder, base_encoder, base_distance)
        _check_numbers(gamma, relative_floor, partners, partner_rows)
        _check_choice("targets", targets, TARGETS)
        if not callable(action_reduction):
            _check_choice("action_reduction", action_reduction, _REDUCTIONS + ("a callable",))
        _check_choice("pairs", pairs, _PAIRS)
        _check_choice("distance_loss", distance_loss, _DISTANCE_LOSSES)
        if partner_loss is not None:
            _check_choice("partner_loss", partner_loss, _DISTANCE_LOSSES)
        _check_choice("transition", transition, _TRANSITIONS)
        _check_choice("base_scale", base_scale, _BASE_SCALES)
        _check_combinations(targets, forward_model, transition, action_reduction, base_distance, bool(partners))
        partners = dict(partners or {})
        self.convert_to_functional(encoder, "encoder_network", create_target_params=True)
        self.forward_model = forward_model
        # psi is used, never changed: no requires_grad_ / eval on the caller's module, and
        # out of parameters() (see FrozenModule).
        self.base_encoder = FrozenModule(base_encoder, save=save_base_encoder) if base_encoder is not None else None
        self.base_distance = base_distance
        self.num_actions = num_actions
        self.action_encoding = action_encoding
        self.gamma = float(gamma)
        self.targets = targets
        self.action_reduction = action_reduction
        self.pairs = pairs
        self.distance_loss = distance_loss
        self.relative_floor = float(relative_floor)
        self.transition = transition
        self.base_scale = base_scale
        self.partners = {name: float(weight) for name, weight in partners.items()}
        self.partner_rows = None if partner_rows is None else int(partner_rows)
        self.partner_loss = partner_loss  # None: distance_loss

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        out = [keys.observation, keys.action, keys.next_observation]
        if self.targets == "successors":
            out.append(keys.successors)
        elif self.targets == "coupled_walk":
            out.append(keys.walk)
        for name in self.partners:
            root = keys.partners if isinstance(keys.partners, tuple) else (keys.partners,)
            out.append((*root, name))
        return out

    def _default_out_keys(self) -> list[NestedKey]:
        out = ["loss_metric"] + (["loss_forward"] if self.targets == "latent_model" else [])
        out += [f"loss_{name}_pairs" for name in self.partners]
        out += ["target_distance", "latent_distance"]
        for name in self.partners:
            out += [f"{name}_target_distance", f"{name}_latent_distance"]
        return out

    # ------------------------------------------------------------------ reading the batch
    def _read(self, tensordict: TensorDictBase, field: str, why: str, root: NestedKey = ()) -> torch.Tensor:
        """The entry of ``tensor_keys.<field>``, or a ``KeyError`` naming it and its ``set_keys``."""
        return read(tensordict, getattr(self.tensor_keys, field), field=field, why=why, root=root)

    def _flat_batch(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The batch with one flat batch dim (row-major, sub-tensordicts too) and, where the
        targets read actions, int64 indices in place of the actions. A shallow copy when
        anything changes: the caller's tensordict is never written."""
        if self.targets in ("latent_model", "same_action"):
            obs = self._read(tensordict, "observation", "the states")
            raw = self._read(tensordict, "action", "the action of each transition")
            action = action_indices(
                raw,
                batch_shape=batch_shape(tensordict, obs),
                key=self.tensor_keys.action,
                encoding=self.action_encoding,
                num_actions=self.num_actions,
            )
            if action is not raw:
                tensordict = tensordict.copy().set(self.tensor_keys.action, action)
        return tensordict.reshape(-1) if tensordict.batch_dims > 1 else tensordict

    def _partner(self, tensordict: TensorDictBase, name: str) -> TensorDictBase:
        root = self.tensor_keys.partners
        root = root if isinstance(root, tuple) else (root,)
        sub = tensordict.get((*root, name), None)
        if sub is None:
            raise KeyError(
                f"the batch has no {key_str((*root, name))} (the partner states of partners={{{name!r}: ...}}): "
                "sample them with the dataset (e.g. load_dataset(..., partners=...)), or move them there with "
                "loss.set_keys(partners=...)."
            )
        return sub

    # ------------------------------------------------------------------ distances
    def _pairwise(self, a: torch.Tensor, b: torch.Tensor, perm: torch.Tensor | None, p: float = 1.0) -> torch.Tensor:
        """Distances between rows: ``[..., N, M]`` for all pairs (``cdist``: no ``N x M x D``
        tensor), ``[..., N]`` for the pairs ``(i, perm[i])``."""
        if perm is None:
            return torch.cdist(a.float(), b.float(), p=p)
        diff = (a.float() - b[..., perm, :].float()).abs()
        return diff.sum(-1) if p == 1.0 else diff.pow(p).sum(-1).pow(1.0 / p)

    def _cost(self, tensordict: TensorDictBase, x: _Future, y: _Future, perm: torch.Tensor | None) -> torch.Tensor:
        """C for the pairs: ``[N, N(, A)]`` or, with a pairing, ``[N(, A)]``."""
        if self.base_encoder is not None:
            return self._pairwise(x.base, y.base, perm)
        c = self.base_distance(tensordict).float()
        batch = tensordict.batch_size[0]
        if c.shape[:2] != (batch, batch) or c.dim() not in (2, 3):
            raise ValueError(
                f"base_distance must return [B, B] or [B, B, num_actions] with B={batch}, got {tuple(c.shape)}."
            )
        if perm is not None:
            c = c[torch.arange(batch, device=c.device), perm]
        return c

    def _transition_distance(self, x: _Future, y: _Future, perm: torch.Tensor | None) -> torch.Tensor:
        """W between the next latents of each action: ``[A, ...]`` (``A = 1`` for same_action)."""
        if self.transition == "deterministic":
            # Deterministic dynamics: W1 under l1 is the l1 distance of the next latents.
            return self._pairwise(x.next, y.next, perm)
        # Closed-form W2 between diagonal Gaussians: sqrt(|mu1 - mu2|^2 + |s1 - s2|^2).
        sq = self._pairwise(x.next, y.next, perm, p=2.0).pow(2) + self._pairwise(
            x.next_std, y.next_std, perm, p=2.0
        ).pow(2)
        return sq.clamp_min(0).sqrt()

    def _target(self, tensordict, x: _Future, y: _Future, perm, scale=None):
        """``d_hat`` for the pairs of ``x`` and ``y`` (all pairs, or ``(i, perm[i])``), and the
        divisor of C (``base_scale``), computed here unless given."""
        base = self._cost(tensordict, x, y, perm)
        if scale is None:
            scale = base.mean().clamp_min(1e-8) if self.base_scale == "batch_mean" else base.new_ones(())
        base = base / scale
        gamma = self.gamma
        if self.targets == "coupled_walk":
            # (1 - gamma) sum_{t<n} gamma^t C(x_t, y_t) + gamma^n ||phi_bar(x_n) - phi_bar(y_n)||_1
            target = (1.0 - gamma) * base
            for t, (bx, by) in enumerate(zip(x.walk_base, y.walk_base), start=1):
                target = target + (1.0 - gamma) * gamma**t * self._pairwise(bx, by, perm) / scale
            n = len(x.walk_base) + 1
            return target + gamma**n * self._pairwise(x.walk_end, y.walk_end, perm), scale
        nxt = self._transition_distance(x, y, perm).movedim(0, -1)  # [..., A]
        if self.targets == "same_action":
            if base.dim() == nxt.dim():  # an action-dependent C: the pair's own action
                base = base.gather(-1, self._pair_action(x, perm).unsqueeze(-1)).squeeze(-1)
            return (1.0 - gamma) * base + gamma * nxt.squeeze(-1), scale
        if base.dim() == nxt.dim() - 1:
            base = base.unsqueeze(-1)
        return reduce_actions((1.0 - gamma) * base + gamma * nxt, self.action_reduction), scale

    def _pair_action(self, x: _Future, perm) -> torch.Tensor:
        a = x.action
        return a.unsqueeze(-1).expand(len(a), len(a)) if perm is None else a

    # ------------------------------------------------------------------ encodings
    def _inputs(self, tensordict: TensorDictBase, obs: torch.Tensor, first: bool, root: NestedKey = ()):
        """What the target needs encoded for one set of states (flat batches; ``root``: where
        the set sits in the batch): the inputs of phi_bar and of psi, each a list of
        ``[N_i, ...]`` observation tensors, states first."""
        keys = self.tensor_keys
        n = obs.shape[0]
        phi_in, psi_in = [obs], [obs]
        if self.targets == "latent_model" and first:  # phi_bar(x') for the forward model's loss
            phi_in.append(self._read(tensordict, "next_observation", "the next observations P learns", root))
        elif self.targets == "successors":
            succ = self._read(
                tensordict, "successors", "the next observation of every action, targets='successors'", root
            )
            if succ.shape[:2] != (n, self.num_actions) or succ.shape[2:] != obs.shape[1:]:
                raise ValueError(
                    f"{key_str(keys.successors)} must be [B, num_actions, *observation] = [{n}, {self.num_actions}, "
                    f"{', '.join(map(str, obs.shape[1:]))}], got {tuple(succ.shape)}."
                )
            phi_in.append(succ.transpose(0, 1).reshape(n * self.num_actions, *obs.shape[1:]))
        elif self.targets == "same_action":
            why = "the data's next observations, targets='same_action'"
            phi_in.append(self._read(tensordict, "next_observation", why, root))
        elif self.targets == "coupled_walk":
            walk = self._read(tensordict, "walk", "states along a coupled random walk, targets='coupled_walk'", root)
            if (
                walk.dim() != obs.dim() + 1
                or walk.shape[0] != n
                or walk.shape[1] < 1
                or walk.shape[2:] != obs.shape[1:]
            ):
                raise ValueError(f"{key_str(keys.walk)} must be [B, n >= 1, *observation], got {tuple(walk.shape)}.")
            steps = walk.transpose(0, 1)  # [n, B, ...]
            phi_in.append(steps[-1])  # phi_bar(x_n): the bootstrapped tail
            psi_in.append(steps[:-1].reshape(-1, *obs.shape[1:]))  # C along steps 1 .. n-1
        return phi_in, psi_in

    @staticmethod
    def _encode(encoder: Callable, tensors: list[torch.Tensor]) -> list[torch.Tensor]:
        """One pass of ``encoder`` over all ``tensors`` (concatenated), split back."""
        out = encoder(torch.cat(tensors, 0))
        return list(out.split([t.shape[0] for t in tensors]))

    @torch.no_grad()
    def _futures(self, sets: list[tuple[TensorDictBase, torch.Tensor, NestedKey]]):
        """:class:`_Future` of each ``(tensordict, observation, root)`` set, with one pass of
        each encoder over everything; also phi_bar(x) and, for ``latent_model``, phi_bar(x') of
        the first set (the batch)."""
        inputs = [self._inputs(td, obs, k == 0, root) for k, (td, obs, root) in enumerate(sets)]
        phi_in = [t for i in inputs for t in i[0]]
        with self.target_encoder_network_params.to_module(self.encoder_network):
            zbar = iter(self._encode(self.encoder_network, phi_in))
        psi = None
        if self.base_encoder is not None:
            psi = iter(self._encode(self.base_encoder, [t for i in inputs for t in i[1]]))
        futures, z_target, z_target_next = [], None, None
        for k, ((td, obs, _), (phi_k, psi_k)) in enumerate(zip(sets, inputs)):
            n = obs.shape[0]
            zbar_k = [next(zbar) for _ in phi_k]
            psi_k = [next(psi) for _ in psi_k] if psi is not None else [None]
            f = _Future(base=psi_k[0])
            if k == 0:
                z_target = zbar_k[0]
            if self.targets == "latent_model":
                f.next, f.next_std = self._model_next(zbar_k[0])
                if k == 0:
                    z_target_next = zbar_k[1]
            elif self.targets == "successors":
                f.next = zbar_k[1].reshape(self.num_actions, n, -1)
            elif self.targets == "same_action":
                f.next = zbar_k[1].unsqueeze(0)
                f.action = self._action(td) if k == 0 else None  # a pair's action is the batch sample's
            else:
                f.walk_end = zbar_k[1]
                f.walk_base = psi_k[1].reshape(-1, n, psi_k[1].shape[-1])
            futures.append(f)
        return futures, z_target, z_target_next

    def _model_next(self, z_target: torch.Tensor):
        """P(phi_bar(x), a) for every action: ``[A, N, D]`` (and the std for gaussian)."""
        batch, dim = z_target.shape
        actions = torch.arange(self.num_actions, device=z_target.device)
        z_rep = z_target.unsqueeze(0).expand(self.num_actions, batch, dim).reshape(-1, dim)
        out = self.forward_model(z_rep, actions.repeat_interleave(batch))
        if self.transition == "deterministic":
            return out.reshape(self.num_actions, batch, dim), None
        mean, std = (t.reshape(self.num_actions, batch, dim) for t in out)
        return mean, std

    def _action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The int64 action indices ``[N]`` of a batch :meth:`_flat_batch` prepared."""
        return tensordict.get(self.tensor_keys.action)

    @torch.no_grad()
    def target_distance(
        self, tensordict: TensorDictBase, z_target: torch.Tensor | None = None, perm: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``d_hat`` of eq. 4 for the batch's pairs (no gradient): ``[B, B]``, or ``[B]`` for
        the pairs ``(i, perm[i])``, over the batch flattened to ``B = prod(batch_size)``
        samples. ``z_target`` (phi_bar of the observations, ``[B, D]``) is used by
        ``targets="latent_model"`` and computed when not given."""
        tensordict = self._flat_batch(tensordict)
        obs = self._read(tensordict, "observation", "the states")
        if z_target is not None and self.targets == "latent_model":
            base = self.base_encoder(obs) if self.base_encoder is not None else None
            nxt, std = self._model_next(z_target)
            future = _Future(base=base, next=nxt, next_std=std)
        else:
            (future,), _, _ = self._futures([(tensordict, obs, ())])
        return self._target(tensordict, future, future, perm)[0]

    # ------------------------------------------------------------------ loss
    def _error(
        self, latent: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None, kind: str | None = None
    ) -> torch.Tensor:
        kind = kind or self.distance_loss
        if kind == "mse":  # eq. 3
            err = (latent - target).pow(2)
        elif kind == "smooth_l1":
            err = F.smooth_l1_loss(latent, target, reduction="none")
        else:
            floor = self.relative_floor * target.detach().mean().clamp_min(1e-12)
            if kind == "relative":
                err = ((latent - target) / (target + floor)).pow(2)
            else:
                err = (torch.log(latent + floor) - torch.log(target + floor)).pow(2)
        if mask is None:
            return err.mean()
        return (err * mask).sum() / mask.sum().clamp_min(1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        tensordict = self._flat_batch(tensordict)  # [*B] -> [N]: pairs over all samples
        obs = self._read(tensordict, "observation", "the states")
        batch = obs.shape[0]
        if batch < 2:
            raise ValueError(
                f"RecursiveMetricLoss needs at least 2 states per batch to form pairs (eq. 3 is over pairs of "
                f"states), got {batch}: sample batches of 2 or more (pretraining: batch_size >= 2)."
            )
        perm = torch.randperm(batch, device=obs.device) if self.pairs == "permutation" else None
        sets = [(tensordict, obs, ())]
        root = keys.partners if isinstance(keys.partners, tuple) else (keys.partners,)
        rows = batch if self.partner_rows is None else min(batch, self.partner_rows)
        for name in self.partners:
            sub = self._partner(tensordict, name)
            sub = sub if rows == batch else sub[:rows]
            sets.append(
                (
                    sub,
                    self._read(sub, "observation", f"the states of the {name!r} partners", (*root, name)),
                    (*root, name),
                )
            )
        futures, z_target, z_target_next = self._futures(sets)
        with torch.no_grad():
            target, scale = self._target(tensordict, futures[0], futures[0], perm)

        z_all = self.encoder_network(torch.cat([o for _, o, _ in sets], 0))
        z = z_all.split([batch] + [rows] * len(self.partners))
        latent = self._pairwise(z[0], z[0], perm)
        mask = None
        if self.targets == "same_action":
            action = self._action(tensordict)
            mask = (action.unsqueeze(-1) == action.unsqueeze(0)) if perm is None else (action == action[perm])
            mask = mask.to(latent.dtype)
        elif self.targets == "coupled_walk" and tensordict.get(keys.walk_action, None) is not None:
            seq = tensordict.get(keys.walk_action).reshape(batch, -1)  # pairs walked by the same actions
            same = (seq.unsqueeze(1) == seq.unsqueeze(0)).all(-1) if perm is None else (seq == seq[perm]).all(-1)
            mask = None if bool(same.all()) else same.to(latent.dtype)
        out = {
            "loss_metric": self._error(latent, target, mask),
            "target_distance": target.mean().detach(),
            "latent_distance": latent.mean().detach(),
        }
        pairing = torch.arange(rows, device=obs.device)
        own = futures[0] if rows == batch else futures[0].head(rows)
        for k, (name, weight) in enumerate(self.partners.items(), start=1):
            with torch.no_grad():
                pair_target, _ = self._target(None, own, futures[k], pairing, scale)
            pair_latent = self._pairwise(z[0][:rows], z[k], pairing)
            out[f"loss_{name}_pairs"] = weight * self._error(pair_latent, pair_target, kind=self.partner_loss)
            out[f"{name}_target_distance"] = pair_target.mean().detach()
            out[f"{name}_latent_distance"] = pair_latent.mean().detach()

        if self.targets == "latent_model":
            # The forward model learns on target latents; no gradient reaches any encoder.
            action = self._action(tensordict)
            prediction = self.forward_model(z_target, action)
            if self.transition == "deterministic":
                out["loss_forward"] = F.mse_loss(prediction.float(), z_target_next.float())
            else:
                mean, std = prediction
                out["loss_forward"] = F.gaussian_nll_loss(mean.float(), z_target_next.float(), std.float().pow(2))
        return TensorDict(out, batch_size=[])
