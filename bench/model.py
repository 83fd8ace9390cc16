"""Transformer speed: deployment with the KV cache vs the original full recompute, and training FLOP/s.

Run by hand (not in CI):

    python bench/model.py                    # about 6 minutes on 2 CPU cores
    python bench/model.py --full-steps 3 --train-steps 1 --skip-full-64

Everything uses the ``paper`` model preset (n_embd 360, 2 layers, 4 heads, 1500-token
vocabulary, 226 text tokens + 400 steps x 3 = 1426-token context) with random weights:
speed does not depend on what the weights learned. All numbers come from this run.

1. **Deployment**, rollouts per second of a whole 400-step episode in the paper maze:

   * *KV cache* (ours): ``TransformerPolicy.condition(...)`` driven by ``langqd.envs.rollout``
     with ``BatchSimulator(n=B)``; the simulator and the sampling are included in the time;
   * *full recompute* (the original): at every step, the whole context padded to the block
     size (226 text + 400 steps) goes through ``model.forward`` and the output at the current
     step is read. A few steps are timed and the episode time is extrapolated (400 x the
     mean step time; every step costs the same since the input is always padded to full
     size). The simulator is left out of this baseline (it costs ~0.1 ms a step).

   Both at batch 1 (the original's) and 64, the ratio printed (goal: >= 50x at batch 1), and
   the time of the paper's test protocol (900 cases x 5 rollouts = 4500 episodes).
2. **Training**, one optimiser step (forward, focal + offset loss, backward, AdamW) on a batch
   of full 400-step trajectories, fp32 and bf16 autocast: trajectories per second and achieved
   FLOP/s. FLOPs are counted honestly, matrix products only: embedding lookups do no
   arithmetic, the BD encoder runs once per sequence, the heads run on the observation tokens
   only, attention scores and their weighted sums are counted over the whole N x N matrix
   (with the paper's dropout 0.1, training runs the plain math attention kernel, which
   computes all of it), and forward + backward are counted as executed by
   ``torch.utils.flop_counter.FlopCounterMode`` (backward is twice the forward); the analytic
   forward count is printed beside it as a check (executed = 3 x analytic). The rows with
   dropout 0 show the same model with the fused (flash) attention kernel, which the counter
   does not see: its causal half of the attention products is added by hand. Achieved FLOP/s
   are compared with the matmul throughput of this machine (``torch.matmul`` of 4096 x 4096
   fp32 and bf16 matrices), measured again right before each row.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from langqd.envs import BatchSimulator, rollout
from langqd.model import (
    KMeansActionCodec,
    LanguageBDTransformer,
    ModelOutput,
    TextTokenizer,
    TransformerConfig,
    TransformerPolicy,
    action_loss,
)
from langqd.model.training import TrainConfig, lr_at, physical_cores, weight_decay_groups

VOCAB = 1500
TEXT_TOKENS = 40  # a typical description ([CLS] + ~38 pieces + [SEP]); batches are padded to their longest text
PROMPT = "Go from the fridge to the sofa, passing by the statue, then stop on the blue tile."
WORDS = (
    "go",
    "to",
    "the",
    "fridge",
    "sofa",
    "bed",
    "statue",
    "fan",
    "stove",
    "chair",
    "table",
    "cactus",
    "bathtub",
    "cabinet",
    "red",
    "blue",
    "tile",
    "then",
    "stop",
)


def timed(fn: Callable[[], object], repeat: int) -> float:
    """Median wall time of ``repeat`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def matmul_flops(dtype: torch.dtype, n: int = 4096, repeat: int = 3) -> float:
    a = torch.randn(n, n).to(dtype)
    b = torch.randn(n, n).to(dtype)
    return 2 * n**3 / timed(lambda: torch.matmul(a, b), repeat)


def tools() -> tuple[TextTokenizer, KMeansActionCodec]:
    rng = np.random.default_rng(0)
    texts = [" ".join(rng.choice(WORDS, size=12)) for _ in range(200)] + [PROMPT]
    tokenizer = TextTokenizer(vocab_size=VOCAB, min_frequency=1).fit(texts)
    codec = KMeansActionCodec(n_init=1, seed=0).fit(rng.uniform(-4, 4, size=(5000, 2)))
    return tokenizer, codec


# -- deployment ---------------------------------------------------------------------------------------------------
def kv_rollouts_per_s(policy: TransformerPolicy, batch: int, episodes: int) -> float:
    conditioned = policy.condition([PROMPT] * batch, np.tile([[500.0, 100.0]], (batch, 1)))
    sim = BatchSimulator(n=batch)
    seconds = timed(lambda: rollout(conditioned, sim, steps=400), episodes)
    return batch / seconds


def full_recompute_step_s(
    model: LanguageBDTransformer, tokenizer: TextTokenizer, codec: KMeansActionCodec, batch: int, steps: int
) -> float:
    """Seconds per step of the original rollout: the whole padded context through forward, every step."""
    cfg = model.config
    ids, _ = tokenizer.encode_batch([PROMPT] * batch)
    text = torch.zeros(batch, cfg.max_text, dtype=torch.int64)  # padded to the full text budget
    text[:, : ids.shape[1]] = torch.from_numpy(ids)
    bd = torch.full((batch, 2), 0.5)
    obs = torch.zeros(batch, cfg.max_steps, cfg.obs_dim)  # padded to all 400 steps
    actions = torch.zeros(batch, cfg.max_steps, cfg.action_dim)
    centres = torch.from_numpy(codec.centre_table())
    gen = torch.Generator().manual_seed(0)
    t = 0

    def one_step() -> None:
        nonlocal t
        with torch.inference_mode():
            out = model(text, None, bd, obs, actions)  # every position, padding included, as the original
            now = ModelOutput(tuple(lg[:, t] for lg in out.logits), tuple(o[:, t] for o in out.offsets))
            picks = torch.stack([torch.multinomial(lg.softmax(-1), 1, generator=gen)[:, 0] for lg in now.logits], -1)
            actions[:, t] = now.actions(picks, centres)
        t = (t + 1) % cfg.max_steps

    return timed(one_step, steps)


# -- training -------------------------------------------------------------------------------------------------------
def analytic_forward_flops(cfg: TransformerConfig, batch: int, n_text: int) -> float:
    """Matmul FLOPs of one forward pass over ``n_text`` text tokens and ``max_steps`` steps, as executed.

    (Checked against ``FlopCounterMode``: equal to the FLOP for a training-mode forward.)
    """
    e, t, n = cfg.n_embd, cfg.max_steps, n_text + 3 * cfg.max_steps

    def mlp(n_in: int, hidden: int, n_out: int) -> int:
        return 2 * (n_in * hidden + hidden * hidden + hidden * n_out)

    encoders = mlp(cfg.bd_dim, 2 * e, e) + t * (mlp(cfg.obs_dim, 2 * e, e) + mlp(cfg.action_dim, 2 * e, e))
    per_layer = n * 2 * (3 * e * e + e * e + 2 * 4 * e * e) + 2 * (2 * n * n * e)  # projections + scores, values
    heads = t * (
        sum(mlp(e, cfg.cls_hidden, k) for k in cfg.head_bins)
        + mlp(e, cfg.offset_hidden, sum(k * d for k, d in zip(cfg.head_bins, cfg.head_dims, strict=True)))
    )
    return float(batch * (encoders + cfg.n_layer * per_layer + heads))


def training(
    model: LanguageBDTransformer, codec: KMeansActionCodec, batch: int, steps: int, bf16: bool
) -> tuple[float, float, float]:
    """(seconds per step, executed FLOPs per step, analytic forward FLOPs per step)."""
    cfg = model.config
    tc = TrainConfig.paper(bf16=bf16)
    gen = torch.Generator().manual_seed(0)
    text = torch.randint(5, VOCAB, (batch, TEXT_TOKENS), generator=gen)
    mask = torch.ones(batch, TEXT_TOKENS, dtype=torch.bool)
    bd = torch.rand(batch, 2, generator=gen)
    obs = torch.rand(batch, cfg.max_steps, cfg.obs_dim, generator=gen)
    actions = torch.rand(batch, cfg.max_steps, cfg.action_dim, generator=gen) * 8 - 4
    ids, _ = codec.encode(actions.numpy())
    action_ids = torch.from_numpy(ids)
    centres = torch.from_numpy(codec.centre_table())
    groups = weight_decay_groups(model, tc.weight_decay)
    opt = torch.optim.AdamW(
        [{"params": g["params"], "weight_decay": g["weight_decay"]} for g in groups], lr=lr_at(tc, 0), betas=tc.betas
    )
    model.train()

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = model(text, mask, bd, obs, actions)
            loss = action_loss(out, action_ids, actions, centres, lam=tc.lam).total
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    with FlopCounterMode(display=False) as counter:
        step()
    executed = float(counter.get_total_flops())
    if cfg.dropout == 0.0:
        # the fused (flash) attention kernel runs, which FlopCounterMode does not see: add what it executes,
        # the causal half of the scores and of the weighted sums, forward (2 N^2 E) and backward (twice that)
        n = TEXT_TOKENS + 3 * cfg.max_steps
        executed += batch * cfg.n_layer * 3 * 2 * n * n * cfg.n_embd
    seconds = timed(step, steps)
    return seconds, executed, analytic_forward_flops(cfg, batch, TEXT_TOKENS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes-1", type=int, default=3, help="KV-cache episodes timed at batch 1")
    parser.add_argument("--episodes-64", type=int, default=1, help="KV-cache episodes timed at batch 64")
    parser.add_argument("--full-steps", type=int, default=5, help="full-recompute steps timed at batch 1")
    parser.add_argument("--full-steps-64", type=int, default=1, help="full-recompute steps timed at batch 64")
    parser.add_argument("--skip-full-64", action="store_true", help="skip the (slow) full recompute at batch 64")
    parser.add_argument("--train-batch", type=int, default=4, help="trajectories per training step")
    parser.add_argument("--train-steps", type=int, default=2, help="training steps timed per precision")
    parser.add_argument("--episodes-512", type=int, default=1, help="bf16 KV-cache episodes timed at batch 512")
    parser.add_argument("--skip-bf16-deploy", action="store_true", help="skip the bf16-weight deployment rows")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: physical cores)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads or physical_cores())
    torch.manual_seed(0)
    cpuinfo = Path("/proc/cpuinfo")
    amx = cpuinfo.is_file() and "amx_bf16" in cpuinfo.read_text()
    capability = torch.backends.cpu.get_cpu_capability()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {capability}, AMX: {amx}")

    peak32 = matmul_flops(torch.float32)
    peak16 = matmul_flops(torch.bfloat16)
    print(f"matmul 4096^2: fp32 {peak32 / 1e9:.0f} GFLOP/s, bf16 {peak16 / 1e9:.0f} GFLOP/s ({peak16 / peak32:.1f}x)")
    print("(the machine may be shared: each training row re-measures its matmul peak right before it)")

    tokenizer, codec = tools()
    cfg = TransformerConfig.paper(VOCAB, head_bins=codec.n_bins)
    model = LanguageBDTransformer(cfg, seed=0).eval()
    print(f"paper model: {model.num_parameters():,} parameters, context {cfg.context} tokens")
    policy = TransformerPolicy(model, tokenizer, codec, seed=0)

    print("\n## Deployment (400-step episodes)\n")
    print("| batch | KV cache rollouts/s | full recompute rollouts/s | ratio | 4500 episodes, KV | 4500, full |")
    print("|---:|---:|---:|---:|---:|---:|")
    for batch, episodes in ((1, args.episodes_1), (64, args.episodes_64)):
        kv = kv_rollouts_per_s(policy, batch, episodes)
        if batch == 64 and args.skip_full_64:
            print(f"| {batch} | {kv:.3g} | (skipped) | | {4500 / kv / 60:.1f} min | |")
            continue
        steps = args.full_steps if batch == 1 else args.full_steps_64
        step_s = full_recompute_step_s(model, tokenizer, codec, batch, steps)
        full = batch / (400 * step_s)
        print(
            f"| {batch} | {kv:.3g} | {full:.3g} | {kv / full:.0f}x | {4500 / kv / 60:.1f} min | "
            f"{4500 / full / 3600:.1f} h |"
        )

    if not args.skip_bf16_deploy:
        # the same policy with its weights (and so its KV cache) in bf16: half the bytes read per step at
        # batch 1, AMX matrix products at large batches; the protocol in chunks of 512 robots
        print("\n| batch | KV cache, bf16 weights, rollouts/s | 4500 episodes |")
        print("|---:|---:|---:|")
        half = TransformerPolicy(LanguageBDTransformer(cfg, seed=0).to(torch.bfloat16).eval(), tokenizer, codec, seed=0)
        for batch, episodes in ((1, args.episodes_1), (64, args.episodes_64), (512, args.episodes_512)):
            kv = kv_rollouts_per_s(half, batch, episodes)
            print(f"| {batch} | {kv:.3g} | {4500 / kv / 60:.1f} min |")

    print(f"\n## Training (batch {args.train_batch} x 400 steps, one optimiser step)\n")
    print("| precision | dropout | s/step | traj/s | executed GFLOP | analytic fwd | GFLOP/s | matmul peak | of peak |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for dropout in (cfg.dropout, 0.0):
        for bf16 in (False, True):
            net = LanguageBDTransformer(cfg.model_copy(update={"dropout": dropout}), seed=0)
            peak = matmul_flops(torch.bfloat16 if bf16 else torch.float32)
            seconds, flops, forward = training(net, codec, args.train_batch, args.train_steps, bf16)
            name = "bf16 autocast" if bf16 else "fp32"
            print(
                f"| {name} | {dropout:g} | {seconds:.2f} | {args.train_batch / seconds:.2f} | {flops / 1e9:.0f} | "
                f"{forward / 1e9:.0f} | {flops / seconds / 1e9:.0f} | {peak / 1e9:.0f} | {flops / seconds / peak:.0%} |"
            )


if __name__ == "__main__":
    main()
