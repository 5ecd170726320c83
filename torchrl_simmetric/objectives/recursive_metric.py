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
from torchrl_simmetric.objectives.estimators import ESTIMATORS, Future, TargetEstimator, make_estimator, reduce_actions

__all__ = ["FrozenModule", "RecursiveMetricLoss", "reduce_actions", "TARGETS"]

ActionReduction = Callable[[torch.Tensor], torch.Tensor]

#: The shorthand strings of ``targets=`` (each names an estimator of :mod:`.estimators`).
TARGETS = tuple(ESTIMATORS)
_REDUCTIONS = ("mean", "max")
_PAIRS = ("all", "permutation")
_DISTANCE_LOSSES = ("mse", "smooth_l1", "relative", "log")
_BASE_SCALES = ("none", "batch_mean")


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


class RecursiveMetricLoss(TransitionLoss):
    """Learn an encoder phi whose latent l1 distances follow a recursive state similarity
    metric (paper Sec. 4.1-4.2, Algorithm 1).

    For every pair (x, y) of a batch the target is (eq. 4)

        d_hat(x, y) = Phi_a [ (1 - gamma) C(x, y, a) + gamma W_a(x, y) ]

    computed without gradient, ``C`` the base distance (by default the l1 distance of a frozen
    base encoder psi, eq. 5) and ``Phi`` the action reduction. ``targets`` is the estimator of
    the future term ``W_a`` (:mod:`~torchrl_simmetric.objectives.estimators`, phi_bar being the
    target encoder): :class:`~.estimators.LatentModelTargets` (the paper, eq. 4; shorthand
    ``"latent_model"`` with ``forward_model`` and ``transition``), :class:`~.estimators.SuccessorTargets`
    (``"successors"``), :class:`~.estimators.SameActionTargets` (``"same_action"``) or
    :class:`~.estimators.CoupledWalkTargets` (``"coupled_walk"``), or one of your own.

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
        forward_model: the latent model of the ``"latent_model"`` shorthand (``None`` with any
            other target); ``LatentModelTargets(forward_model)`` is the same.

    Keyword Args:
        base_encoder: frozen encoder psi; ``C(x, y) = ||psi(x) - psi(y)||_1`` (the paper).
        base_distance: instead of ``base_encoder``, any ``C``: a callable taking the
            (flattened) batch tensordict and returning ``[B, B]`` or, action-dependent,
            ``[B, B, num_actions]`` (all-pairs targets without partners, not ``coupled_walk``).
        num_actions: size of the discrete action space; may be left out when
            ``action_spec`` gives it.
        gamma: discount of eq. 2 (paper: 0.75).
        targets: a :class:`~.estimators.TargetEstimator`, or one of :data:`TARGETS` (above;
            the paper: ``"latent_model"``).
        action_reduction: ``"mean"`` (paper), ``"max"`` (bisimulation-style), or a callable
            mapping per-action distances ``[..., num_actions]`` to ``[...]``, e.g. a
            policy-weighted mean ``lambda d: (d * weights).sum(-1)``.
        pairs: ``"all"`` (paper: every ordered pair of the batch, ``i == j`` included) or
            ``"permutation"`` (DBC-style: B pairs ``(i, perm(i))``).
        distance_loss: ``"mse"``, ``"smooth_l1"``, ``"relative"`` or ``"log"`` (above).
        relative_floor: ``e`` of the relative and log errors, in units of the mean target.
        transition: the ``"latent_model"`` shorthand's ``transition`` (``"deterministic"``,
            the paper, or ``"gaussian"``).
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
        targets: str | TargetEstimator = "latent_model",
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
        if not callable(action_reduction):
            _check_choice("action_reduction", action_reduction, _REDUCTIONS + ("a callable",))
        _check_choice("pairs", pairs, _PAIRS)
        _check_choice("distance_loss", distance_loss, _DISTANCE_LOSSES)
        if partner_loss is not None:
            _check_choice("partner_loss", partner_loss, _DISTANCE_LOSSES)
        _check_choice("base_scale", base_scale, _BASE_SCALES)
        estimator = make_estimator(targets, forward_model, transition)
        if base_distance is not None and partners:
            raise ValueError(
                "a base_distance callable gives C for the batch's own pairs only; coupled_walk "
                "targets and partners need C of other states: pass base_encoder instead."
            )
        partners = dict(partners or {})
        self.convert_to_functional(encoder, "encoder_network", create_target_params=True)
        self.estimator = estimator
        self.forward_model = estimator.forward_model  # registered here: trained, saved and moved with the loss
        # psi is used, never changed: no requires_grad_ / eval on the caller's module, and
        # out of parameters() (see FrozenModule).
        self.base_encoder = FrozenModule(base_encoder, save=save_base_encoder) if base_encoder is not None else None
        self.base_distance = base_distance
        self.num_actions = num_actions
        self.action_encoding = action_encoding
        self.gamma = float(gamma)
        self.action_reduction = action_reduction
        self.pairs = pairs
        self.distance_loss = distance_loss
        self.relative_floor = float(relative_floor)
        self.base_scale = base_scale
        self.partners = {name: float(weight) for name, weight in partners.items()}
        self.partner_rows = None if partner_rows is None else int(partner_rows)
        self.partner_loss = partner_loss  # None: distance_loss
        estimator.check(self)

    @property
    def targets(self) -> str:
        """The estimator's name (``"latent_model"``, ..., or ``"custom"``)."""
        return self.estimator.name

    @property
    def transition(self) -> str:
        """The latent model's transition (``"deterministic"`` for model-free targets)."""
        return getattr(self.estimator, "transition", "deterministic")

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        out = [keys.observation, keys.action, keys.next_observation, *self.estimator.in_keys(keys)]
        for name in self.partners:
            root = keys.partners if isinstance(keys.partners, tuple) else (keys.partners,)
            out.append((*root, name))
        return out

    def _default_out_keys(self) -> list[NestedKey]:
        out = ["loss_metric", *self.estimator.out_keys()]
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
        if self.estimator.reads_actions:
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

    def _cost(self, tensordict: TensorDictBase, x: Future, y: Future, perm: torch.Tensor | None) -> torch.Tensor:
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

    def _target(self, tensordict, x: Future, y: Future, perm, scale=None):
        """``d_hat`` for the pairs of ``x`` and ``y`` (all pairs, or ``(i, perm[i])``), and the
        divisor of C (``base_scale``), computed here unless given."""
        base = self._cost(tensordict, x, y, perm)
        if scale is None:
            scale = base.mean().clamp_min(1e-8) if self.base_scale == "batch_mean" else base.new_ones(())
        return self.estimator.target(self, base / scale, x, y, perm, scale), scale

    # ------------------------------------------------------------------ encodings
    @staticmethod
    def _encode(encoder: Callable, tensors: list[torch.Tensor]) -> list[torch.Tensor]:
        """One pass of ``encoder`` over all ``tensors`` (concatenated), split back."""
        out = encoder(torch.cat(tensors, 0))
        return list(out.split([t.shape[0] for t in tensors]))

    @torch.no_grad()
    def _futures(self, sets: list[tuple[TensorDictBase, torch.Tensor, NestedKey]]):
        """:class:`~.estimators.Future` of each ``(tensordict, observation, root)`` set, with one
        pass of each encoder over everything the estimator asks for; also phi_bar(x) of the
        first set (the batch) and what the estimator's own losses need of it."""
        inputs = []
        for k, (td, obs, root) in enumerate(sets):
            phi_extra, psi_extra = self.estimator.inputs(self, td, obs, k == 0, root)
            inputs.append(([obs, *phi_extra], [obs, *psi_extra]))
        phi_in = [t for i in inputs for t in i[0]]
        with self.target_encoder_network_params.to_module(self.encoder_network):
            zbar = iter(self._encode(self.encoder_network, phi_in))
        psi = None
        if self.base_encoder is not None:
            psi = iter(self._encode(self.base_encoder, [t for i in inputs for t in i[1]]))
        futures, z_target, extra = [], None, None
        for k, ((td, obs, _), (phi_k, psi_k)) in enumerate(zip(sets, inputs)):
            zbar_k = [next(zbar) for _ in phi_k]
            psi_k = [next(psi) for _ in psi_k] if psi is not None else [None] * len(psi_k)
            future, own = self.estimator.future(self, td, obs, zbar_k, psi_k, k == 0)
            if k == 0:
                z_target, extra = zbar_k[0], own
            futures.append(future)
        return futures, z_target, extra

    def _action(self, tensordict: TensorDictBase) -> torch.Tensor:
        """The int64 action indices ``[N]`` of a batch :meth:`_flat_batch` prepared."""
        return tensordict.get(self.tensor_keys.action)

    @torch.no_grad()
    def target_distance(
        self, tensordict: TensorDictBase, z_target: torch.Tensor | None = None, perm: torch.Tensor | None = None
    ) -> torch.Tensor:
        """``d_hat`` of eq. 4 for the batch's pairs (no gradient): ``[B, B]``, or ``[B]`` for
        the pairs ``(i, perm[i])``, over the batch flattened to ``B = prod(batch_size)``
        samples. ``z_target`` (phi_bar of the observations, ``[B, D]``) is used by the latent
        model's targets and computed when not given."""
        tensordict = self._flat_batch(tensordict)
        obs = self._read(tensordict, "observation", "the states")
        if z_target is not None and hasattr(self.estimator, "predict"):
            base = self.base_encoder(obs) if self.base_encoder is not None else None
            nxt, std = self.estimator.predict(self, z_target)
            future = Future(base=base, next=nxt, next_std=std)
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
        futures, z_target, extra = self._futures(sets)
        with torch.no_grad():
            target, scale = self._target(tensordict, futures[0], futures[0], perm)

        z_all = self.encoder_network(torch.cat([o for _, o, _ in sets], 0))
        z = z_all.split([batch] + [rows] * len(self.partners))
        latent = self._pairwise(z[0], z[0], perm)
        mask = self.estimator.pair_mask(self, tensordict, batch, perm)
        if mask is not None:
            mask = mask.to(latent.dtype)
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
        # The estimator's own terms (the latent model learns on target latents: no gradient
        # reaches any encoder).
        out.update(self.estimator.losses(self, tensordict, z_target, extra))
        return TensorDict(out, batch_size=[])
