"""The steering policy network: text prefix + goal-aware closed-loop step, exact 0.1-grid action head.

Why a second model beside :class:`~langqd.model.LanguageBDTransformer`: the paper's robot is
chaotic in closed loop (half a rounding step of wheel noise moves the end point by 7 % of the
diagonal), so a target read only at the start cannot be reached; the policy has to correct all
the way, which needs "where am I relative to the target". :class:`SteeringModel` gets that at
every step from its **own history**: the pose dead-reckoned from its past actions and bumpers
(:class:`~langqd.envs.Odometry`), the goal in the robot's frame and the steps remaining
(:func:`goal_features`). The prompt is encoded once by a small bidirectional transformer (the
text prefix) that every step reads through cross-attention.

Reading order: :class:`ActionGrid` (the action alphabet), :class:`SteeringConfig`,
:func:`goal_features` (the inputs, the same function in training and deployment), the pieces,
then :class:`SteeringModel`: ``encode_text`` once per prompt, ``hidden`` per step, the action
head (``log_likelihood`` for training, ``sample`` for deployment).

Action head. The repertoire's actions lie on a 0.1 grid (the paper rounds them) clipped to
+-4: 81 values per wheel. ``head="autoregressive"`` predicts the left wheel, then the right wheel
given the left, so the joint distribution over the 81 x 81 pairs is exact and keeps the two
wheels' coordination (going straight = equal wheels); ``head="independent"`` predicts both
wheels independently (the per-dimension codec's factorisation, on the exact grid).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from langqd.errors import InputError
from langqd.model._configs import SteeringConfig

__all__ = ["PromptMemory", "SteeringModel", "goal_features"]


def _fourier(values: Tensor, frequencies: int) -> Tensor:
    """(..., k) values in [0, 1] -> (..., 2 k F) ``sin, cos(2^j pi v)``, j < F."""
    if frequencies == 0:
        return values.new_zeros((*values.shape[:-1], 0))
    scales = math.pi * 2.0 ** torch.arange(frequencies, dtype=values.dtype, device=values.device)
    u = (values[..., None] * scales).flatten(-2)
    return torch.cat([torch.sin(u), torch.cos(u)], dim=-1)


def goal_features(
    observations: Tensor, poses: Tensor, goals: Tensor, steps_left: Tensor, config: SteeringConfig
) -> Tensor:
    """The per-step inputs of :class:`SteeringModel`, computed the same way in training and deployment.

    ``observations`` (S, D) raw sensor readings; ``poses`` (S, 3) the robot's *own estimate*
    ``[x, y, theta]`` (world frame, from :class:`~langqd.envs.Odometry`); ``goals`` (S, 2) the
    world-frame position to reach; ``steps_left`` (S,) how many actions remain until it must be
    there (``horizon - t`` for the final target). Returns (S, ``config.n_features``) float32:
    scaled observations; the pose; the goal; the goal in the robot's frame (forward, left),
    its distance and bearing, at two scales (the whole maze and 30 units, for the last
    approach); the steps remaining and the speed they require; Fourier features of the pose
    and of the goal.
    """
    obs = observations.float() / torch.tensor(config.obs_scale, dtype=torch.float32, device=observations.device)
    w = config.world_size
    p = poses.double()
    g = goals.double()
    x, y, th = p[:, 0] / w, p[:, 1] / w, p[:, 2]
    gx, gy = g[:, 0] / w, g[:, 1] / w
    c, s = torch.cos(th), torch.sin(th)
    dx, dy = gx - x, gy - y
    fwd, side = dx * c + dy * s, -dx * s + dy * c  # the goal in the robot's frame (maze units)
    dist = torch.sqrt(dx * dx + dy * dy)
    unit = torch.where(dist > 1e-9, 1.0 / dist.clamp_min(1e-9), torch.zeros_like(dist))
    left = steps_left.double().clamp_min(0.0)
    near = w / 30.0  # 30 world units
    speed = (dist * w / left.clamp_min(1.0)) / config.max_speed
    parts = [
        torch.stack(
            [
                x,
                y,
                c,
                s,
                gx,
                gy,
                4.0 * fwd,
                4.0 * side,
                4.0 * dist,
                fwd * unit,
                side * unit,
                torch.tanh(near * fwd),
                torch.tanh(near * side),
                left / config.horizon,
                torch.tanh(speed),
                (left <= 0).double(),
            ],
            dim=-1,
        ).float(),
        _fourier(torch.stack([x, y], dim=-1).float(), config.frequencies),
        _fourier(torch.stack([gx, gy], dim=-1).float(), config.frequencies),
    ]
    return torch.cat([obs, *parts], dim=-1)


class _EncoderBlock(nn.Module):
    """Pre-LayerNorm bidirectional transformer block over the prompt tokens (padding masked)."""

    def __init__(self, embd: int, n_head: int) -> None:
        super().__init__()
        self.n_head = n_head
        self.ln_1 = nn.LayerNorm(embd)
        self.qkv = nn.Linear(embd, 3 * embd)
        self.proj = nn.Linear(embd, embd)
        self.ln_2 = nn.LayerNorm(embd)
        self.fc = nn.Linear(embd, 4 * embd)
        self.fc_out = nn.Linear(4 * embd, embd)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        b, n, e = x.shape
        q, k, v = self.qkv(self.ln_1(x)).split(e, dim=2)
        q, k, v = (t.view(b, n, self.n_head, -1).transpose(1, 2) for t in (q, k, v))  # (B, nh, N, hd)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None, None, :])
        x = x + self.proj(y.transpose(1, 2).reshape(b, n, e))
        out: Tensor = x + self.fc_out(F.gelu(self.fc(self.ln_2(x))))
        return out


class PromptMemory(NamedTuple):
    """A batch of encoded prompts, ready for every step to read.

    ``kv``: per cross-attention layer, the keys and values of the prompt tokens (B, L, 2E),
    projected once per prompt; ``mask`` (B, L): True on real tokens.
    """

    kv: tuple[Tensor, ...]
    mask: Tensor


class _CrossAttention(nn.Module):
    """One query per step (from the trunk) attending over that step's prompt tokens."""

    def __init__(self, hidden: int, embd: int, n_head: int) -> None:
        super().__init__()
        self.n_head = n_head
        self.ln = nn.LayerNorm(hidden)
        self.q = nn.Linear(hidden, embd)
        self.kv = nn.Linear(embd, 2 * embd)
        self.out = nn.Linear(embd, hidden)

    def forward(self, h: Tensor, kv: Tensor, mask: Tensor, rows: Tensor | None) -> Tensor:
        """``h`` (S, H); this layer's prompt keys and values ``kv`` (B, L, 2E) and ``mask`` (B, L).

        ``rows`` (S,) names each step's prompt (None: step i reads prompt i).
        """
        if rows is not None:
            kv, mask = kv[rows], mask[rows]
        s, n, e2 = kv.shape
        q = self.q(self.ln(h)).view(s, self.n_head, 1, -1)  # (S, nh, 1, hd)
        k, v = torch.split(kv, e2 // 2, dim=2)
        k, v = (t.reshape(s, n, self.n_head, -1).transpose(1, 2) for t in (k, v))  # (S, nh, L, hd)
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None, None, :])  # (S, nh, 1, hd)
        out: Tensor = h + self.out(y.reshape(s, e2 // 2))
        return out


class _ResBlock(nn.Module):
    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.ln = nn.LayerNorm(hidden)
        self.fc = nn.Linear(hidden, 2 * hidden)
        self.out = nn.Linear(2 * hidden, hidden)

    def forward(self, h: Tensor) -> Tensor:
        out: Tensor = h + self.out(F.gelu(self.fc(self.ln(h))))
        return out


class SteeringModel(nn.Module):
    """Text prefix + goal-aware per-step trunk + 0.1-grid action head; see the module docstring.

    Training: ``prompts = model.encode_text(ids, text_mask)`` once per batch of prompts, then
    ``model(features, prompts, rows, actions)`` (the mean negative log-likelihood) for the step
    rows (``rows`` maps each step to its prompt). Deployment: ``encode_text`` once per episode,
    then ``model.sample(model.hidden(features, prompts), ...)`` at every step.
    """

    def __init__(self, config: SteeringConfig, *, seed: int | None = 0) -> None:
        super().__init__()
        self.config = config
        cfg = config
        self.n_actions = cfg.grid().size
        if seed is not None:
            state = torch.get_rng_state()
            torch.manual_seed(seed)
        self.tok = nn.Embedding(cfg.vocab_size, cfg.text_embd)
        self.pos = nn.Embedding(cfg.max_text, cfg.text_embd)
        self.text_blocks = nn.ModuleList([_EncoderBlock(cfg.text_embd, cfg.n_head) for _ in range(cfg.text_layers)])
        self.text_ln = nn.LayerNorm(cfg.text_embd)
        self.inp = nn.Linear(cfg.n_features, cfg.hidden)
        self.blocks = nn.ModuleList([_ResBlock(cfg.hidden) for _ in range(cfg.n_block)])
        self.cross = nn.ModuleDict(
            {str(b): _CrossAttention(cfg.hidden, cfg.text_embd, cfg.n_head) for b in cfg.cross_at}
        )
        self.head_ln = nn.LayerNorm(cfg.hidden)
        self.left = nn.Linear(cfg.hidden, self.n_actions)
        self.left_emb = nn.Embedding(self.n_actions, cfg.hidden)
        self.right_fc = nn.Linear(cfg.hidden, cfg.hidden)
        self.right = nn.Linear(cfg.hidden, self.n_actions)
        if seed is not None:
            torch.set_rng_state(state)

    def num_parameters(self) -> int:
        """Number of trainable parameters."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    # -- text --------------------------------------------------------------------------------
    def encode_text(self, text_ids: Tensor, text_mask: Tensor) -> PromptMemory:
        """(B, L) ids and (B, L) bool mask -> the prompts' :class:`PromptMemory` (encoded, projected once)."""
        if text_ids.ndim != 2 or text_ids.shape != text_mask.shape:
            raise InputError(f"text_ids and text_mask must be (B, L), got {tuple(text_ids.shape)}")
        n = text_ids.shape[1]
        if n > self.config.max_text:
            raise InputError(f"prompts of {n} tokens exceed the model's max_text={self.config.max_text}")
        x = self.tok(text_ids) + self.pos(torch.arange(n, device=text_ids.device))
        mask = text_mask.bool()
        for block in self.text_blocks:
            x = block(x, mask)
        x = self.text_ln(x)
        layers = [cast(_CrossAttention, self.cross[str(b)]) for b in self.config.cross_at]
        return PromptMemory(tuple(layer.kv(x) for layer in layers), mask)

    # -- one step ----------------------------------------------------------------------------
    def hidden(self, features: Tensor, prompts: PromptMemory, rows: Tensor | None = None) -> Tensor:
        """(S, F) features, the prompts and each step's prompt ``rows`` (S,) -> (S, H) state.

        ``rows=None`` means one prompt per step (B = S), as in deployment.
        """
        h = self.inp(features)
        layer = dict(zip(self.config.cross_at, prompts.kv, strict=True))
        for b, block in enumerate(self.blocks):
            h = block(h)
            if b in layer:
                h = self.cross[str(b)](h, layer[b], prompts.mask, rows)
        out: Tensor = self.head_ln(h)
        return out

    def _right_logits(self, h: Tensor, left: Tensor) -> Tensor:
        if self.config.head == "autoregressive":
            h = h + self.left_emb(left)
        out: Tensor = self.right(F.gelu(self.right_fc(h)))
        return out

    def log_likelihood(self, h: Tensor, actions: Tensor) -> Tensor:
        """(S,) log-probability of the grid actions (S, 2) int64 under the head (the training objective)."""
        left_lp = F.log_softmax(self.left(h).float(), dim=-1).gather(1, actions[:, :1]).squeeze(1)
        right = self._right_logits(h, actions[:, 0]).float()
        right_lp = F.log_softmax(right, dim=-1).gather(1, actions[:, 1:]).squeeze(1)
        return left_lp + right_lp

    def sample(
        self, h: Tensor, *, temperature: float = 1.0, generator: torch.Generator | None = None, greedy: bool = False
    ) -> Tensor:
        """(S, H) states -> (S, 2) int64 grid actions: the left wheel, then the right given it."""

        def pick(logits: Tensor) -> Tensor:
            if greedy:
                return logits.argmax(dim=-1)
            probs = torch.softmax(logits.float() / temperature, dim=-1)
            return torch.multinomial(probs, 1, generator=generator).squeeze(1)

        left = pick(self.left(h))
        right = pick(self._right_logits(h, left))
        return torch.stack([left, right], dim=1)

    def forward(self, features: Tensor, prompts: PromptMemory, rows: Tensor | None, actions: Tensor) -> Tensor:
        """Mean negative log-likelihood of ``actions`` (S, 2) at the steps ``features`` (S, F)."""
        return -self.log_likelihood(self.hidden(features, prompts, rows), actions).mean()

    def extra_repr(self) -> str:
        return f"parameters={self.num_parameters():,}, head={self.config.head}"

    @staticmethod
    def config_json(config: SteeringConfig) -> dict[str, Any]:
        """The config as JSON-ready values (checkpoints store it)."""
        return config.model_dump(mode="json")
