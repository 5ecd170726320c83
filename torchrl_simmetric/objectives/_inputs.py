"""How the transition losses read a batch: its keys, its leading batch dims and its actions.

Both losses take what TorchRL pipelines produce: a tensordict of any batch shape ``[*B]``
(a replay buffer's ``[B]``, a collector's ``[T, B]``), whose pairs and transitions are taken
over all ``prod(B)`` samples, and discrete actions in either of TorchRL's encodings, which
:func:`action_indices` turns into the one int64 index per transition the models take.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Categorical, Composite, MultiCategorical, MultiOneHot, OneHot, TensorSpec

__all__ = [
    "ACTION_ENCODINGS",
    "action_indices",
    "batch_shape",
    "key_str",
    "no_value_estimator",
    "read",
    "spec_encoding",
]

#: The action encodings the losses decode: TorchRL's ``Categorical`` (an index ``[*B]`` or
#: ``[*B, 1]``) and ``OneHot`` (``[*B, A]``, bool or numeric).
ACTION_ENCODINGS = ("categorical", "one_hot")

_EXPECTED = (
    "expected one action index per transition (integer [*B] or [*B, 1], TorchRL's Categorical) or one "
    "one-hot row per transition (bool or numeric [*B, A], TorchRL's OneHot)"
)
_MULTI_FIX = (
    "these losses need one discrete action per transition: combine the sub-actions into one joint action "
    "(index a_0 * n_1 + a_1 for two sub-actions of n_0 and n_1 values, n_0 * n_1 actions): append "
    "torchrl_simmetric.envs.JointAction() to the env, after torchrl.envs.ActionDiscretizer for a continuous "
    "action space (ActionDiscretizer alone gives one index per action dim, a MultiCategorical)"
)


def key_str(key: NestedKey) -> str:
    """``'observation'`` or ``('next', 'observation')``, as the messages print keys."""
    return repr(key if isinstance(key, str) else tuple(key))


def _as_tuple(key: NestedKey) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def read(tensordict: TensorDictBase, key: NestedKey, *, field: str, why: str, root: NestedKey = ()) -> torch.Tensor:
    """``tensordict[key]``, or a ``KeyError`` naming the key (under ``root``, a sub-tensordict's
    place in the batch, for the message) and the ``loss.set_keys(field=...)`` that fixes it."""
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(
            f"the batch has no {key_str((*_as_tuple(root), *_as_tuple(key)))} ({why}): add it, or point the loss "
            f"at your key with loss.set_keys({field}=...)."
        )
    return value


def batch_shape(tensordict: TensorDictBase, observation: torch.Tensor) -> torch.Size:
    """The leading batch dims ``[*B]``: the tensordict's ``batch_size``, or, for a tensordict
    without batch dims, dim 0 of the observations (one flat batch, as before batch dims were
    read)."""
    return tensordict.batch_size if tensordict.batch_dims else observation.shape[:1]


def spec_encoding(action_spec: TensorSpec) -> tuple[str, int]:
    """``(encoding, num_actions)`` of a TorchRL action spec: ``("categorical", n)`` for
    ``Categorical``, ``("one_hot", n)`` for ``OneHot`` (a ``Composite`` gives its ``"action"``
    entry). Several sub-actions (``MultiCategorical``, ``MultiOneHot``, ``Binary``) are refused,
    except a single one, which is one discrete action."""
    if isinstance(action_spec, Composite):
        leaves = list(action_spec.keys(True, True))
        if "action" in action_spec.keys():
            action_spec = action_spec["action"]
        elif len(leaves) == 1:
            action_spec = action_spec[leaves[0]]
        else:
            raise ValueError(
                f"action_spec is a Composite with entries {leaves} and no 'action': pass the action's own spec, "
                "e.g. env.full_action_spec[key]."
            )
    if isinstance(action_spec, (MultiCategorical, MultiOneHot)):
        nvec = torch.as_tensor(action_spec.nvec)
        if nvec.shape[-1:] == (1,):  # one sub-action (ActionDiscretizer on a [1] action): one discrete action
            encoding = "categorical" if isinstance(action_spec, MultiCategorical) else "one_hot"
            return encoding, int(nvec.reshape(-1)[0])
        raise ValueError(
            f"action_spec is a {type(action_spec).__name__} of {nvec.shape[-1]} sub-actions "
            f"({nvec.reshape(-1, nvec.shape[-1])[0].tolist()} values): {_MULTI_FIX}; then pass its Categorical "
            "or OneHot spec."
        )
    if isinstance(action_spec, Binary):
        raise ValueError(
            f"action_spec is a Binary spec of {action_spec.shape[-1:].numel()} independent on/off sub-actions: "
            f"{_MULTI_FIX}; then pass its Categorical or OneHot spec."
        )
    if isinstance(action_spec, OneHot):
        return "one_hot", int(action_spec.space.n)
    if isinstance(action_spec, Categorical):
        return "categorical", int(action_spec.space.n)
    raise TypeError(
        f"action_spec must be a TorchRL Categorical or OneHot spec (e.g. env.action_spec of a discrete env), got "
        f"{type(action_spec).__name__}: these losses need one discrete action per transition."
    )


def action_indices(
    action: torch.Tensor,
    *,
    batch_shape: torch.Size,
    key: NestedKey,
    encoding: str | None = None,
    num_actions: int | None = None,
) -> torch.Tensor:
    """One int64 action index per transition, ``[*batch_shape]``, from either TorchRL encoding.

    * an integer index ``[*B]`` or ``[*B, 1]`` (``Categorical``) is returned as int64 (the same
      tensor when it already is one);
    * a one-hot ``[*B, A]`` (``OneHot``; bool, integer or float) gives the index of its 1.

    ``encoding`` (from the loss's ``action_spec``) says which one to expect; without it the
    shape and dtype decide, and a ``[*B, A]`` tensor is checked to be one-hot (each row a
    single 1, the rest 0; one host sync, which an ``action_spec`` spares). With
    ``num_actions`` the one-hot width must equal it. Anything else (float indices, which a
    cast would truncate; continuous actions; several sub-actions per transition) raises a
    ``ValueError`` naming ``key``, the shape and dtype received and the fix.
    """
    batch = tuple(batch_shape)
    received = f"{key_str(key)} holds {str(action.dtype).replace('torch.', '')} actions of shape {list(action.shape)}"
    if tuple(action.shape[: len(batch)]) != batch:
        raise ValueError(
            f"{received} but the batch's leading dims are {list(batch)}: {_EXPECTED}, laid out like the batch."
        )
    event = tuple(action.shape[len(batch) :])
    integer = not (action.is_floating_point() or action.is_complex() or action.dtype == torch.bool)
    if encoding in (None, "categorical") and event in ((), (1,)) and integer:
        index = action if event == () else action.squeeze(-1)
        if num_actions is not None and index.numel() and not bool(((index >= 0) & (index < num_actions)).all()):
            raise ValueError(
                f"{received} with values from {int(index.min())} to {int(index.max())}, but the loss has "
                f"{num_actions} actions: indices must lie in [0, {num_actions - 1}] (check the env's action spec)."
            )
        return index if index.dtype == torch.int64 else index.long()
    if encoding in (None, "one_hot") and len(event) == 1 and (encoding == "one_hot" or event[0] > 1):
        width = event[0]
        if num_actions is not None and width != num_actions:
            raise ValueError(
                f"{received}: a one-hot row has one entry per action, but the loss has {num_actions} actions; "
                f"{_EXPECTED}. If the {width} columns are sub-actions (MultiCategorical / MultiOneHot): {_MULTI_FIX}."
            )
        if encoding is None and not _is_one_hot(action):
            kind = "float" if action.is_floating_point() else "integer"
            raise ValueError(
                f"{received} whose rows are not one-hot (a single 1, the rest 0): {_EXPECTED}. {kind.capitalize()} "
                f"[*B, {width}] actions that are not one-hot are continuous actions or several sub-actions per "
                f"transition (MultiCategorical / MultiOneHot): {_MULTI_FIX}. Passing action_spec= to the loss "
                "states the encoding."
            )
        return (action if action.dtype != torch.bool else action.to(torch.uint8)).argmax(-1)
    if event in ((), (1,)) and action.is_floating_point():
        raise ValueError(
            f"{received}: {_EXPECTED}. Float actions are not cast (a cast would truncate them): store action "
            "indices as int64 (e.g. action.long() where they are written), or discretise continuous actions "
            "with torchrl.envs.transforms.ActionDiscretizer."
        )
    if encoding is not None:
        expected = (
            f"an integer index [{', '.join(map(str, batch))}] or [{', '.join(map(str, (*batch, 1)))}]"
            if encoding == "categorical"
            else f"a one-hot [{', '.join(map(str, (*batch, num_actions or 'A')))}]"
        )
        raise ValueError(f"{received}, but action_spec is {encoding}: expected {expected}.")
    several = f" {_MULTI_FIX}." if len(event) > 1 or (len(event) == 1 and integer) else ""
    raise ValueError(f"{received}: {_EXPECTED}.{several}")


def _is_one_hot(action: torch.Tensor) -> bool:
    if action.dtype == torch.bool:
        return bool((action.sum(-1) == 1).all())
    binary = (action == 0) | (action == 1)
    return bool(torch.logical_and(binary.all(), (action.sum(-1) == 1).all()))


def no_value_estimator(loss) -> NotImplementedError:
    """The error ``make_value_estimator`` raises on a loss that learns a representation."""
    return NotImplementedError(
        f"{type(loss).__name__} has no value estimator: it learns a representation from transitions and reads "
        "no rewards or returns, so make_value_estimator / value_estimator do not apply. Give the value estimator "
        "to the loss of the RL algorithm beside it (e.g. DQNLoss)."
    )
