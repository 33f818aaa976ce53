#!/usr/bin/env python3
"""The frozen encoder's forward pass, `trainer bench encode` beside a PyTorch reference of the
same architecture and widths, run alternately in one invocation so that both see the same load.
Not used by CI (PyPI's torch is a large install).

The reference is trainer/src/perception/model.rs's `Encoder` (the paper, appendix A): DroNet
(5 x 5 stride-2 stem, 3 x 3 stride-2 max pool, three residual blocks `conv3x3_s2(relu(x)) ->
relu -> conv3x3 + conv1x1_s2(x)`, ReLU, flatten) on both cameras, the hidden ReLU layer, and
the mean latent `mu` (the first half of the output layer), on 2 x H x W inputs, no gradient.
PyTorch runs it eager (NCHW), channels-last and as a frozen TorchScript trace; the table shows
its best of the three. The Rust side is the fast path (`encode_ms_per_batch`) and burn's
forward pass (`burn_encode_ms_per_batch`), from the same `trainer bench encode --json` run.
Figures are medians over `--rounds` alternating rounds; each is printed with the load average.

    cargo build --release -p trainer
    python3 scripts/encoder_side_by_side.py --threads 1,2 --widths 8:8,16,32 32:32,64,128
"""

import argparse
import json
import os
import statistics
import subprocess
import time
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
warnings.filterwarnings("ignore", category=FutureWarning)

import torch  # noqa: E402
from torch import nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class Block(nn.Module):
    def __init__(self, c_in, c_out):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, 2, 1)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, 1, 1)
        self.shortcut = nn.Conv2d(c_in, c_out, 1, 2, 0)

    def forward(self, x):
        y = self.conv2(F.relu(self.conv1(F.relu(x))))
        return y + self.shortcut(x)


class Encoder(nn.Module):
    def __init__(self, stem, blocks, height, width, hidden, latent):
        super().__init__()
        self.stem = nn.Conv2d(2, stem, 5, 2, 2)
        chans = [stem] + list(blocks)
        self.blocks = nn.Sequential(*[Block(a, b) for a, b in zip(chans, chans[1:])])
        h, w = -(-height // 4), -(-width // 4)
        for _ in blocks:
            h, w = -(-h // 2), -(-w // 2)
        self.hidden = nn.Linear(2 * blocks[-1] * h * w, hidden)
        self.out = nn.Linear(hidden, 2 * latent)
        self.latent = latent

    def forward(self, views):  # [2n, 2, H, W] -> mu [n, latent]
        x = F.max_pool2d(self.stem(views), 3, 2, 1)
        x = F.relu(self.blocks(x)).flatten(1)
        x = x.reshape(x.shape[0] // 2, -1)
        return self.out(F.relu(self.hidden(x)))[:, : self.latent]


def time_ms(fn, x, warmup, iters):
    for _ in range(warmup):
        fn(x)
    runs = []
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(iters):
            fn(x)
        runs.append((time.perf_counter() - t) * 1e3 / iters)
    return statistics.median(runs)


def torch_round(stem, blocks, threads, args):
    """Milliseconds per batch of each PyTorch variant."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = Encoder(stem, blocks, args.height, args.width, args.hidden, args.latent).eval()
    x = torch.rand(2 * args.envs, 2, args.height, args.width)
    out = {}
    with torch.inference_mode():
        out["torch_eager_ms"] = time_ms(model, x, args.warmup, args.iters)
        cl = model.to(memory_format=torch.channels_last)
        xc = x.contiguous(memory_format=torch.channels_last)
        out["torch_channels_last_ms"] = time_ms(cl, xc, args.warmup, args.iters)
    try:
        with torch.no_grad():
            ts = torch.jit.freeze(torch.jit.trace(model.to(memory_format=torch.contiguous_format), x))
        with torch.inference_mode():
            out["torch_script_ms"] = time_ms(ts, x, args.warmup, args.iters)
    except Exception as e:  # TorchScript is deprecated; newer torch may lack it
        print(f"TorchScript unavailable: {e}", flush=True)
    return out


def rust_round(stem, blocks, threads, args):
    cmd = [args.trainer, "--threads", str(threads), "bench", "encode", "--json",
           "--envs", str(args.envs), "--batches", str(args.batches), "--repeats", "3",
           "--set", f"model.stem_filters={stem}",
           "--set", f"model.block_filters=[{','.join(map(str, blocks))}]",
           "--set", f"model.encoder_hidden={args.hidden}",
           "--set", f"env.camera.width={args.width}", "--set", f"env.camera.height={args.height}"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    return {"fast_ms": r["encode_ms_per_batch"], "burn_ms": r["burn_encode_ms_per_batch"]}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--widths", nargs="+", default=["8:8,16,32", "32:32,64,128"],
                   help="STEM:B1,B2,B3 (the committed widths, the paper's)")
    p.add_argument("--envs", type=int, default=24, help="envs per batch (2 views each)")
    p.add_argument("--width", type=int, default=210)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--latent", type=int, default=24)
    p.add_argument("--rounds", type=int, default=3, help="alternating Rust/PyTorch rounds")
    p.add_argument("--batches", type=int, default=10, help="timed batches per Rust run")
    p.add_argument("--iters", type=int, default=10, help="timed batches per PyTorch run")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--trainer", default=os.path.join(ROOT, "target/release/trainer"))
    args = p.parse_args()
    rows = []
    for spec in args.widths:
        stem, blocks = spec.split(":")
        stem, blocks = int(stem), [int(b) for b in blocks.split(",")]
        for threads in [int(t) for t in args.threads.split(",")]:
            rounds = []
            for i in range(args.rounds):
                r = rust_round(stem, blocks, threads, args)
                r.update(torch_round(stem, blocks, threads, args))
                r["load"] = os.getloadavg()[0]
                print(f"widths {spec} threads {threads} round {i}: "
                      + ", ".join(f"{k} {v:.2f}" for k, v in r.items()), flush=True)
                rounds.append(r)
            row = {k: statistics.median(r[k] for r in rounds) for k in rounds[0]}
            variants = [k for k in row if k.startswith("torch_")]
            row["torch_best_ms"] = min(row[k] for k in variants)
            row["torch_best"] = min(variants, key=lambda k: row[k])[len("torch_"):-len("_ms")]
            row.update(widths=spec, threads=threads)
            rows.append(row)
    print()
    print(f"{'widths':<14}{'thr':>4}{'fast ms':>9}{'burn ms':>9}{'torch ms':>10} {'(best)':<14}"
          f"{'burn/fast':>10}{'torch/fast':>11}{'load':>6}")
    for r in rows:
        print(f"{r['widths']:<14}{r['threads']:>4}{r['fast_ms']:>9.2f}{r['burn_ms']:>9.1f}"
              f"{r['torch_best_ms']:>10.2f} {r['torch_best']:<14}{r['burn_ms'] / r['fast_ms']:>10.2f}"
              f"{r['torch_best_ms'] / r['fast_ms']:>11.2f}{r['load']:>6.1f}")
    print(json.dumps({"torch": torch.__version__, "envs": args.envs, "rows": rows}))


if __name__ == "__main__":
    main()
