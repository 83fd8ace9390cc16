"""The optimiser both trainers share: AdamW with decay on the matrices only, one step, its state as files.

The optimiser state is written as safetensors (the tensors) plus JSON (the param groups and
scalars), never pickle: :func:`optimizer_to_files` and :func:`optimizer_from_files`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from langqd.errors import FormatError
from langqd.model._checkpoint import load_tensors

__all__ = [
    "adamw",
    "optimizer_from_files",
    "optimizer_step",
    "optimizer_to_files",
    "restore_optimizer",
    "weight_decay_groups",
]

_NO_DECAY_MODULES: tuple[type[nn.Module], ...] = (
    nn.Embedding,
    nn.LayerNorm,
    nn.GroupNorm,
    nn.BatchNorm1d,
    nn.BatchNorm2d,
    *((nn.RMSNorm,) if hasattr(nn, "RMSNorm") else ()),
)


def weight_decay_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """AdamW parameter groups: decay on the weight matrices, none on biases, norms and embeddings.

    * **decayed**: every parameter with two or more dimensions that is not owned by an
      embedding or normalisation layer, i.e. the weights of the linear maps (attention, MLPs,
      modality encoders, heads). Shrinking them is the regulariser weight decay is meant to be.
    * **not decayed**: biases and other vectors (they shift, not scale; decaying them only
      biases the model towards zero outputs), LayerNorm gains (decay would pull them to 0,
      i.e. towards switching the normalised signal off) and embedding tables (token,
      position and timestep lookups: each row is updated only when its id occurs, so decay
      would erase rare tokens and late timesteps between their updates).

    This is minGPT's rule, which the paper's code inherits; SPEC section 6 says "weight decay
    on non-bias weights". Each group carries ``"names"`` (for logging) besides ``"params"``.
    """
    decay: dict[str, nn.Parameter] = {}
    no_decay: dict[str, nn.Parameter] = {}
    seen: set[int] = set()
    for module_name, module in model.named_modules():
        for param_name, param in module.named_parameters(recurse=False):
            if id(param) in seen or not param.requires_grad:
                continue
            seen.add(id(param))
            full = f"{module_name}.{param_name}" if module_name else param_name
            if param.ndim >= 2 and not isinstance(module, _NO_DECAY_MODULES):
                decay[full] = param
            else:
                no_decay[full] = param
    return [
        {"params": list(decay.values()), "names": list(decay), "weight_decay": weight_decay},
        {"params": list(no_decay.values()), "names": list(no_decay), "weight_decay": 0.0},
    ]


def adamw(
    model: nn.Module, *, lr: float, betas: tuple[float, float], weight_decay: float, eps: float = 1e-8
) -> tuple[torch.optim.AdamW, list[dict[str, Any]]]:
    """AdamW over :func:`weight_decay_groups` (``foreach=False``: the same numbers on every machine); and the groups."""
    groups = weight_decay_groups(model, weight_decay)
    optimizer = torch.optim.AdamW(
        [{"params": g["params"], "weight_decay": g["weight_decay"]} for g in groups],
        lr=lr,
        betas=betas,
        eps=eps,
        weight_decay=weight_decay,
        foreach=False,
    )
    return optimizer, groups


def optimizer_step(
    optimizer: torch.optim.Optimizer, model: nn.Module, loss: torch.Tensor, grad_clip: float | None
) -> float:
    """Back-propagate ``loss``, clip the global gradient norm to ``grad_clip`` (None: off), step; return the norm."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()  # type: ignore[no-untyped-call]
    # with max_norm=inf the norm is measured and the gradients are left as they are
    clip = grad_clip if grad_clip is not None else math.inf
    grad_norm = float(nn.utils.clip_grad_norm_(model.parameters(), clip))
    optimizer.step()
    return grad_norm


def optimizer_to_files(optimizer: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The optimiser state as (tensors for safetensors, JSON-able param groups and scalars)."""
    state = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            if isinstance(value, torch.Tensor):
                tensors[f"state.{index}.{key}"] = value
            else:
                scalars.setdefault(str(index), {})[key] = value
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state["param_groups"]]
    return tensors, {"param_groups": groups, "scalars": scalars}


def optimizer_from_files(
    optimizer: torch.optim.Optimizer, tensors: Mapping[str, torch.Tensor], meta: Mapping[str, Any], source: Path
) -> None:
    """Inverse of :func:`optimizer_to_files`; a :class:`FormatError` naming ``source`` if it does not fit."""
    try:
        groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in meta["param_groups"]]
        state: dict[int, dict[str, Any]] = {}
        for name, value in tensors.items():
            _, index, key = name.split(".", 2)
            state.setdefault(int(index), {})[key] = value
        for index, entry in meta.get("scalars", {}).items():
            state.setdefault(int(index), {}).update(entry)
        optimizer.load_state_dict({"state": state, "param_groups": groups})
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise FormatError(
            f"the optimiser state in {source} does not fit this model's optimiser ({exc}); "
            "it belongs to another model: resume with the same model or start in a fresh out_dir"
        ) from exc


def restore_optimizer(
    optimizer: torch.optim.Optimizer, path: Path, document: Mapping[str, Any], *, rng_key: str, source: Path
) -> None:
    """Load the optimiser state file ``path`` (checked against ``document``) and this process's RNG state.

    ``document`` is the checkpoint's training state (``tensors_sha256``, ``optimizer``);
    ``rng_key`` names this process's RNG tensor in the file (the other ``rng`` tensors are dropped).
    """
    tensors = load_tensors(path, sha256=document.get("tensors_sha256"), what="optimiser state file")
    rng = tensors.pop(rng_key, None)
    for key in [k for k in tensors if k == "rng" or k.startswith("rng.")]:
        tensors.pop(key)
    optimizer_from_files(optimizer, tensors, document.get("optimizer", {}), source)
    if rng is not None:
        torch.set_rng_state(rng)
