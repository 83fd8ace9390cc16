"""The language- and behaviour-conditioned causal transformer, the whole network in one file.

Reading order: the pieces (:class:`_MLP`, :class:`_SelfAttention`, :class:`_Block`), then
:class:`LanguageBDTransformer` itself: embeddings, the attention mask, ``forward`` (training,
the whole sequence at once) and ``prefill`` / ``step`` (deployment, a few tokens at a time).
Its settings are :class:`~langqd.model.TransformerConfig` (every size, with the ``paper`` and
``cpu`` presets; :mod:`langqd.model._configs`); what it returns (:class:`ModelOutput`) and the
incremental state it carries (:class:`KVCache`) are in :mod:`langqd.model._outputs`.

The sequence (SPEC section 6) is the text, then three tokens per trajectory step::

    T_1 .. T_L | b, o_0, a_0 | b, o_1, a_1 | ... | b, o_{T-1}, a_{T-1}

``b`` is the target behaviour descriptor, ``o_t`` the observation and ``a_t`` the action of
step t. The output at each observation token ``o_t`` predicts ``a_t``; ``a_t`` comes after
``o_t``, so under the causal mask the prediction never sees its own answer. Deployment adds
``a_{t-1}, b, o_t`` at step t, which builds exactly the same sequence one step at a time.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from langqd.errors import ConfigError, InputError
from langqd.model._configs import TransformerConfig
from langqd.model._outputs import KVCache, ModelOutput

__all__ = ["LanguageBDTransformer"]


# =============================================================================================
# 1. Building blocks
# =============================================================================================
class _MLP(nn.Module):
    """in -> hidden -> hidden -> out with GELU: the embeddings of b, o, a and the output heads."""

    def __init__(self, n_in: int, hidden: int, n_out: int) -> None:
        super().__init__()
        self.fc1 = nn.Linear(n_in, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, n_out)

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.fc3(F.gelu(self.fc2(F.gelu(self.fc1(x)))))  # (..., n_in) -> (..., n_out)
        return out


class _BDEmbedding(_MLP):
    """The BD's MLP, optionally fed Fourier features of the BD (``bd_frequencies``); same weight names as _MLP."""

    scales: Tensor  # (F,) pi * 2^k, a buffer that is not saved (it follows from the config)

    def __init__(self, bd_dim: int, frequencies: int, hidden: int, n_out: int) -> None:
        super().__init__(bd_dim * (1 + 2 * frequencies), hidden, n_out)
        scales = math.pi * 2.0 ** torch.arange(frequencies, dtype=torch.float32)
        self.register_buffer("scales", scales, persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        if self.scales.numel():
            u = x.float()[..., None] * self.scales.float()  # (..., bd_dim, F), in float32 whatever the weights
            waves = torch.cat([torch.sin(u).flatten(-2), torch.cos(u).flatten(-2)], dim=-1)
            x = torch.cat([x, waves.to(x.dtype)], dim=-1)
        return super().forward(x)


class _SelfAttention(nn.Module):
    """Multi-head causal self-attention through ``F.scaled_dot_product_attention``."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.n_head = cfg.n_head
        self.dropout = cfg.dropout
        self.qkv = nn.Linear(cfg.n_embd, 3 * cfg.n_embd, bias=cfg.bias)
        self.proj = nn.Linear(cfg.n_embd, cfg.n_embd, bias=cfg.bias)
        self.resid_drop = nn.Dropout(cfg.dropout)

    def forward(
        self, x: Tensor, mask: Tensor | None, kv: tuple[Tensor, Tensor] | None = None, start: int = 0
    ) -> Tensor:
        """Attend ``x`` (B, N, E); ``mask`` (B or 1, 1, N, S) True = may attend, None = plain causal.

        With ``kv`` (this layer's cache buffers (B, nh, capacity, hd)), the new keys and values
        are written at slots ``start .. start + N`` and the queries attend slots ``0 .. start + N``.
        """
        b, n, e = x.shape
        q, k, v = self.qkv(x).split(e, dim=2)
        q = q.view(b, n, self.n_head, -1).transpose(1, 2)  # (B, nh, N, hd)
        k = k.view(b, n, self.n_head, -1).transpose(1, 2)  # (B, nh, N, hd)
        v = v.view(b, n, self.n_head, -1).transpose(1, 2)  # (B, nh, N, hd)
        if kv is not None:
            k_buf, v_buf = kv
            k_buf[:, :, start : start + n] = k
            v_buf[:, :, start : start + n] = v
            k, v = k_buf[:, :, : start + n], v_buf[:, :, : start + n]  # (B, nh, S, hd)
        if mask is None and k.shape[2] != n:
            raise InputError("internal: a cached attention step needs an explicit mask")
        p = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p, is_causal=mask is None)
        y = y.transpose(1, 2).reshape(b, n, e)  # (B, N, E): heads side by side again
        out: Tensor = self.resid_drop(self.proj(y))
        return out


class _Block(nn.Module):
    """A GPT-2 pre-LayerNorm block: x + attn(ln(x)), then x + mlp(ln(x)) with a 4 x n_embd MLP."""

    def __init__(self, cfg: TransformerConfig) -> None:
        super().__init__()
        self.ln_1 = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.attn = _SelfAttention(cfg)
        self.ln_2 = nn.LayerNorm(cfg.n_embd, bias=cfg.bias)
        self.fc = nn.Linear(cfg.n_embd, 4 * cfg.n_embd, bias=cfg.bias)
        self.proj = nn.Linear(4 * cfg.n_embd, cfg.n_embd, bias=cfg.bias)
        self.mlp_drop = nn.Dropout(cfg.dropout)

    def forward(
        self, x: Tensor, mask: Tensor | None, kv: tuple[Tensor, Tensor] | None = None, start: int = 0
    ) -> Tensor:
        x = x + self.attn(self.ln_1(x), mask, kv, start)  # (B, N, E)
        out: torch.Tensor = x + self.mlp_drop(self.proj(F.gelu(self.fc(self.ln_2(x)))))  # (B, N, E)
        return out


# =============================================================================================
# 2. The model
# =============================================================================================
class LanguageBDTransformer(nn.Module):
    """Decoder-only transformer conditioned on a text and a target BD, predicting actions (SPEC section 6).

    ``forward`` runs training batches; :meth:`prefill` and :meth:`step` run deployment with a
    KV cache, exactly equal to ``forward`` over the same sequence. Weights are initialised
    GPT-2 style (normal(0, 0.02), residual projections scaled by 1/sqrt(2 n_layer)) from a
    ``torch.Generator`` seeded with ``seed``: the same seed gives the same weights.
    """

    def __init__(self, config: TransformerConfig, *, seed: int = 0) -> None:
        super().__init__()
        if not isinstance(config, TransformerConfig):
            raise ConfigError(f"config must be a TransformerConfig, got {type(config).__name__}")
        self.config = config
        e = config.n_embd
        # embeddings: text = token + position; b, o, a = MLP (2 hidden layers of 2 x n_embd) + timestep
        self.token_embedding = nn.Embedding(config.vocab_size, e)
        self.position_embedding = nn.Embedding(config.text_positions, e)
        self.timestep_embedding = nn.Embedding(config.timesteps, e)
        self.bd_embedding = _BDEmbedding(config.bd_dim, config.bd_frequencies, 2 * e, e)
        self.obs_embedding = _MLP(config.obs_dim, 2 * e, e)
        self.action_embedding = _MLP(config.action_dim, 2 * e, e)
        self.embed_drop = nn.Dropout(config.dropout)
        # the trunk
        self.blocks = nn.ModuleList([_Block(config) for _ in range(config.n_layer)])
        self.ln_f = nn.LayerNorm(e, bias=config.bias)
        # heads, read at the observation tokens
        self.cluster_heads = nn.ModuleList([_MLP(e, config.cls_hidden, k) for k in config.head_bins])
        self._offset_sizes = [k * d for k, d in zip(config.head_bins, config.head_dims, strict=True)]
        self.offset_head = _MLP(e, config.offset_hidden, sum(self._offset_sizes))
        self._init_weights(seed)

    def _init_weights(self, seed: int) -> None:
        gen = torch.Generator().manual_seed(int(seed))
        residual_std = 0.02 / math.sqrt(2 * self.config.n_layer)
        with torch.no_grad():
            for name, module in self.named_modules():
                if isinstance(module, nn.Linear):
                    std = residual_std if name.startswith("blocks.") and name.endswith(".proj") else 0.02
                    nn.init.normal_(module.weight, 0.0, std, generator=gen)
                    if module.bias is not None:
                        nn.init.zeros_(module.bias)
                elif isinstance(module, nn.Embedding):
                    nn.init.normal_(module.weight, 0.0, 0.02, generator=gen)

    def num_parameters(self) -> int:
        """Total number of parameters (embedding tables included)."""
        return sum(p.numel() for p in self.parameters())

    # -- embeddings -------------------------------------------------------------------------
    def _embed_text(self, text_ids: Tensor) -> Tensor:
        positions = torch.arange(text_ids.shape[1], device=text_ids.device)  # (L,)
        out: Tensor = self.token_embedding(text_ids) + self.position_embedding(positions)  # (B, L, E)
        return out

    def _embed_actions(self, actions: Tensor) -> Tensor:
        """(..., action_dim) actions -> (..., E): their MLP, fed zeros when ``action_inputs`` is False."""
        out: Tensor = self.action_embedding(actions if self.config.action_inputs else torch.zeros_like(actions))
        return out

    def _check_text(self, text_ids: Tensor, text_mask: Tensor | None) -> Tensor | None:
        """Validate the text; return the (B, L) key mask, or None when every text token is attended."""
        cfg = self.config
        if text_ids.ndim != 2 or text_ids.dtype not in (torch.int64, torch.int32):
            raise InputError(f"text_ids must be a (B, L) integer tensor, got {text_ids.dtype} {tuple(text_ids.shape)}")
        b, n = text_ids.shape
        if not 1 <= n <= cfg.max_text:
            raise InputError(
                f"the text has {n} tokens but the model's budget is 1..{cfg.max_text} (max_text); "
                "shorten the prompt or encode it with truncation"
            )
        if n and (int(text_ids.min()) < 0 or int(text_ids.max()) >= cfg.vocab_size):
            raise InputError(f"text_ids must lie in [0, vocab_size={cfg.vocab_size}); is this the model's tokenizer?")
        if text_mask is None or not cfg.text_mask:
            return None
        if text_mask.shape != (b, n) or text_mask.dtype != torch.bool:
            raise InputError(
                f"text_mask must be a ({b}, {n}) bool tensor, got {text_mask.dtype} {tuple(text_mask.shape)}"
            )
        return None if bool(text_mask.all()) else text_mask.to(text_ids.device)

    def _timesteps(self, t0: Tensor | int, b: int, n_steps: int, device: torch.device) -> Tensor:
        """(B, T) absolute step indices ``t0 + 0 .. t0 + T - 1``, checked against max_steps."""
        start = torch.as_tensor(t0, dtype=torch.int64, device=device).reshape(-1)
        if start.numel() not in (1, b):
            raise InputError(f"t0 must be an int or a ({b},) tensor of start steps, got shape {tuple(start.shape)}")
        steps = start.reshape(-1, 1) + torch.arange(n_steps, device=device)  # (B or 1, T)
        if n_steps and (int(steps.min()) < 0 or int(steps.max()) >= self.config.max_steps):
            raise InputError(
                f"steps {int(steps.min())}..{int(steps.max())} fall outside 0..{self.config.max_steps - 1} "
                "(max_steps); use shorter windows or a config with a larger max_steps"
            )
        return steps.expand(b, n_steps)

    # -- the attention mask -----------------------------------------------------------------
    def _full_mask(self, key_valid: Tensor | None, n_text: int, n_steps: int, device: torch.device) -> Tensor | None:
        """(B or 1, 1, N, N) bool mask of the training sequence, or None for the plain causal fast path.

        A token attends to itself and to earlier tokens, except padded text (``key_valid``) and,
        with a window W, trajectory tokens W or more steps older than its own step.
        """
        window = self.config.window
        banded = window is not None and window < n_steps
        if key_valid is None and not banded:
            return None
        n = n_text + 3 * n_steps
        index = torch.arange(n, device=device)
        allowed = index[None, :] <= index[:, None]  # (N, N) causal
        if banded:
            assert window is not None
            text_steps = torch.full((n_text,), -1, dtype=torch.int64, device=device)
            step = torch.cat([text_steps, torch.arange(n_steps, device=device).repeat_interleave(3)])  # (N,)
            traj = step >= 0
            allowed &= ~(traj[:, None] & traj[None, :] & (step[:, None] - step[None, :] >= window))
        mask = allowed[None, None]  # (1, 1, N, N)
        if key_valid is not None:
            traj_valid = torch.ones(key_valid.shape[0], 3 * n_steps, dtype=torch.bool, device=device)
            keys = torch.cat([key_valid, traj_valid], dim=1)  # (B, N)
            mask = (mask & keys[:, None, None, :]) | torch.eye(n, dtype=torch.bool, device=device)
        return mask

    # -- training: the whole sequence -------------------------------------------------------
    def forward(
        self,
        text_ids: Tensor,
        text_mask: Tensor | None,
        bd: Tensor,
        obs: Tensor,
        actions: Tensor,
        t0: Tensor | int = 0,
    ) -> ModelOutput:
        """Predict the action of every step from the whole sequence at once.

        Args:
            text_ids: (B, L) int64 token ids, right-padded, ``L <= max_text``.
            text_mask: (B, L) bool, True on real tokens (ignored when ``config.text_mask`` is
                False); None attends to every text token.
            bd: (B, bd_dim) normalised target behaviour descriptors.
            obs: (B, T, obs_dim) normalised observations.
            actions: (B, T, action_dim) actions in wheel units; ``actions[:, t]`` is placed after
                ``obs[:, t]``, so it only informs the predictions of later steps.
            t0: absolute timestep of ``obs[:, 0]`` (an int or a (B,) tensor), for windows cut
                out of longer episodes.

        Returns:
            :class:`ModelOutput` with (B, T, ...) logits and offsets.
        """
        cfg = self.config
        key_valid = self._check_text(text_ids, text_mask)
        b, n_text = text_ids.shape
        if obs.ndim != 3 or obs.shape[0] != b or obs.shape[2] != cfg.obs_dim:
            raise InputError(f"obs must have shape ({b}, T, {cfg.obs_dim}), got {tuple(obs.shape)}")
        n_steps = obs.shape[1]
        if actions.shape != (b, n_steps, cfg.action_dim):
            raise InputError(f"actions must have shape {(b, n_steps, cfg.action_dim)}, got {tuple(actions.shape)}")
        if bd.shape != (b, cfg.bd_dim):
            raise InputError(f"bd must have shape ({b}, {cfg.bd_dim}), got {tuple(bd.shape)}")
        if n_steps < 1:
            raise InputError("obs must hold at least one step")
        steps = self._timesteps(t0, b, n_steps, obs.device)  # (B, T)
        ts = self.timestep_embedding(steps)  # (B, T, E)
        tokens = (
            torch.stack(
                [
                    self.bd_embedding(bd)[:, None, :].expand_as(ts),  # b: (B, T, E)
                    self.obs_embedding(obs),  # o_t: (B, T, E)
                    self._embed_actions(actions),  # a_t: (B, T, E)
                ],
                dim=2,
            )
            + ts[:, :, None, :]
        )  # (B, T, 3, E)
        x = torch.cat([self._embed_text(text_ids), tokens.flatten(1, 2)], dim=1)  # (B, L + 3T, E)
        x = self.embed_drop(x)
        mask = self._full_mask(key_valid, n_text, n_steps, x.device)
        for block in self.blocks:
            x = block(x, mask)
        return self._heads(x[:, n_text + 1 :: 3])  # the observation tokens: (B, T, E)

    def _heads(self, h: Tensor) -> ModelOutput:
        h = self.ln_f(h)  # (..., E)
        logits = tuple(head(h) for head in self.cluster_heads)  # (..., bins_h) each
        flat = self.offset_head(h).split(self._offset_sizes, dim=-1)  # (..., bins_h * dims_h) each
        offsets = tuple(
            part.unflatten(-1, (k, d))
            for part, k, d in zip(flat, self.config.head_bins, self.config.head_dims, strict=True)
        )  # (..., bins_h, dims_h) each
        return ModelOutput(logits, offsets)

    # -- deployment: a KV cache -------------------------------------------------------------
    def prefill(self, text_ids: Tensor, text_mask: Tensor | None, bd: Tensor | None = None) -> KVCache:
        """Encode the text prefix once and return a :class:`KVCache` ready for step 0.

        ``bd``, when given, is embedded here once: a step whose ``bd`` equals it reuses that
        embedding (the target is constant over an episode) instead of running the BD MLP
        again. Runs under ``torch.inference_mode``; put the model in ``eval()`` first
        for outputs equal to ``forward`` (dropout is otherwise active).
        """
        cfg = self.config
        with torch.inference_mode():
            key_valid = self._check_text(text_ids, text_mask)
            b, n_text = text_ids.shape
            if bd is not None and bd.shape != (b, cfg.bd_dim):
                raise InputError(f"bd must have shape ({b}, {cfg.bd_dim}), got {tuple(bd.shape)}")
            if cfg.window is None:  # grows by doubling as the episode goes on
                steps = min(cfg.max_steps, 64)
            else:  # fixed: the band, the step being added and some slack, so compaction is rare
                steps = min(cfg.max_steps, cfg.window + 2 + max(1, cfg.window // 4))
            capacity = n_text + 3 * steps
            weight = self.token_embedding.weight
            shape = (b, cfg.n_head, capacity, cfg.n_embd // cfg.n_head)
            cache = KVCache(
                keys=[torch.zeros(shape, dtype=weight.dtype, device=weight.device) for _ in self.blocks],
                values=[torch.zeros(shape, dtype=weight.dtype, device=weight.device) for _ in self.blocks],
                slot_step=torch.full((capacity,), -1, dtype=torch.int64, device=weight.device),
                text_valid=key_valid,
                n_text=n_text,
            )
            if bd is not None:
                cache.bd = bd.clone()
                cache.bd_embedded = self.bd_embedding(bd)  # (B, E)
            x = self.embed_drop(self._embed_text(text_ids))  # (B, L, E)
            mask = self._full_mask(key_valid, n_text, 0, x.device)
            for block, k, v in zip(self.blocks, cache.keys, cache.values, strict=True):
                x = block(x, mask, (k, v), 0)
            cache.length = n_text
        return cache

    def step(self, cache: KVCache, bd: Tensor, obs_t: Tensor, prev_action: Tensor | None, t: int) -> ModelOutput:
        """Process step ``t``: append ``a_{t-1}`` (when t > 0), ``b`` and ``o_t``; predict ``a_t``.

        Args:
            cache: from :meth:`prefill`, advanced by the previous steps (updated in place).
            bd: (B, bd_dim) normalised target BDs.
            obs_t: (B, obs_dim) normalised observations of step t.
            prev_action: (B, action_dim) action taken at step t - 1 (None at t = 0).
            t: the step, which must be ``cache.next_step`` (steps are processed in order).

        Returns:
            :class:`ModelOutput` with (B, ...) logits and offsets: the prediction at ``o_t``.
        """
        cfg = self.config
        with torch.inference_mode():
            b = cache.batch_size
            if t != cache.next_step:
                raise InputError(f"step t={t} but the cache expects t={cache.next_step}; process steps in order")
            if t >= cfg.max_steps:
                raise InputError(f"t={t} is past the last step the model embeds ({cfg.max_steps - 1}, max_steps)")
            if (prev_action is None) != (t == 0):
                raise InputError("prev_action must be None at t = 0 and the (B, action_dim) action of t - 1 after")
            if bd.shape != (b, cfg.bd_dim) or obs_t.shape != (b, cfg.obs_dim):
                raise InputError(
                    f"bd and obs_t must have shapes ({b}, {cfg.bd_dim}) and ({b}, {cfg.obs_dim}), "
                    f"got {tuple(bd.shape)} and {tuple(obs_t.shape)}"
                )
            device = cache.slot_step.device
            now = self.timestep_embedding(torch.tensor([t], device=device))  # (1, E)
            bd_e = cache.bd_embedded
            if bd_e is None or cache.bd is None or not torch.equal(bd, cache.bd):
                bd_e = self.bd_embedding(bd)
            new = [bd_e + now, self.obs_embedding(obs_t) + now]  # (B, E) each
            new_steps = [t, t]
            if prev_action is not None:
                if prev_action.shape != (b, cfg.action_dim):
                    raise InputError(
                        f"prev_action must have shape ({b}, {cfg.action_dim}), got {tuple(prev_action.shape)}"
                    )
                before = self.timestep_embedding(torch.tensor([t - 1], device=device))
                new.insert(0, self._embed_actions(prev_action) + before)
                new_steps.insert(0, t - 1)
            x = self.embed_drop(torch.stack(new, dim=1))  # (B, n, E), n = 2 or 3
            n = x.shape[1]
            self._reserve(cache, n, t)
            start = cache.length
            cache.slot_step[start : start + n] = torch.tensor(new_steps, device=device)
            mask = self._step_mask(cache, start, n, torch.tensor(new_steps, device=device))
            for block, k, v in zip(self.blocks, cache.keys, cache.values, strict=True):
                x = block(x, mask, (k, v), start)
            cache.length = start + n
            cache.next_step = t + 1
            return self._heads(x[:, -1])  # the output at o_t: (B, E)

    def _step_mask(self, cache: KVCache, start: int, n: int, q_steps: Tensor) -> Tensor:
        """(B or 1, 1, n, S) mask of the n new tokens over the S = start + n filled slots."""
        s = start + n
        device = q_steps.device
        slots = torch.arange(s, device=device)
        query = torch.arange(n, device=device)
        allowed = slots[None, :] <= start + query[:, None]  # (n, S): causal among the new tokens
        window = self.config.window
        if window is not None:
            slot_step = cache.slot_step[:s]
            traj = slot_step >= 0
            allowed &= ~(traj[None, :] & (q_steps[:, None] - slot_step[None, :] >= window))
        mask = allowed[None, None]  # (1, 1, n, S)
        if cache.text_valid is not None:
            traj_valid = torch.ones(cache.batch_size, s - cache.n_text, dtype=torch.bool, device=device)
            keys = torch.cat([cache.text_valid, traj_valid], dim=1)  # (B, S)
            mask = mask & keys[:, None, None, :]
        return mask

    def _reserve(self, cache: KVCache, n: int, t: int) -> None:
        """Make room for n more slots: drop slots outside the window first, then grow by doubling."""
        if cache.length + n <= cache.capacity:
            return
        window = self.config.window
        if window is not None:
            # the oldest query still to come is a_{t-1} (step t - 1): it needs steps >= t - window
            traj = cache.slot_step[cache.n_text : cache.length]
            stale = int((traj < t - window).sum())
            if stale:
                lo, hi = cache.n_text, cache.length
                for buf in (*cache.keys, *cache.values):
                    buf[:, :, lo : hi - stale] = buf[:, :, lo + stale : hi].clone()
                cache.slot_step[lo : hi - stale] = cache.slot_step[lo + stale : hi].clone()
                cache.slot_step[hi - stale : hi] = -1
                cache.length -= stale
        if cache.length + n <= cache.capacity:
            return
        grow = max(cache.capacity, n)
        cache.keys = [torch.cat([k, k.new_zeros(*k.shape[:2], grow, k.shape[3])], dim=2) for k in cache.keys]
        cache.values = [torch.cat([v, v.new_zeros(*v.shape[:2], grow, v.shape[3])], dim=2) for v in cache.values]
        cache.slot_step = torch.cat([cache.slot_step, cache.slot_step.new_full((grow,), -1)])
