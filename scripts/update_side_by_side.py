#!/usr/bin/env python3
"""One Shared-TD3 update iteration, `trainer bench update` beside the PyTorch reference of the
same computation (scripts/pytorch_reference.py), run alternately in one invocation so that both
see the same machine state. Not used by CI (PyPI's torch is a large install).

For each thread count, each round runs the Rust benchmark for every sequence length, then the
PyTorch reference of the three variants at the same lengths, with the same batch, iteration and
warm-up counts. The table gives medians over the rounds (wall ms per iteration, and CPU ms of
all threads) and `torch / wingman`: above 1 means wingman is faster.

    cargo build --release -p trainer
    python3 scripts/update_side_by_side.py --threads 1,2 --seq-lens 50,10 --rounds 5
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import warnings

warnings.filterwarnings("ignore", message="Failed to initialize NumPy")
warnings.filterwarnings("ignore", category=UserWarning)

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch  # noqa: E402

import pytorch_reference as ref  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
VARIANTS = [("shared-td3", "shared"), ("no-temporal-decoder", "no_decoder"), ("standard-td3", "standard")]


def rust_round(threads, args):
    """{seq_len: {key: (wall ms, cpu ms)}} from one `trainer bench update --json` run."""
    cmd = [args.trainer, "--threads", str(threads), "bench", "update", "--json",
           "--iters", str(args.iters), "--warmup", str(args.warmup), "--batch", str(args.batch),
           "--seq-lens", args.seq_lens]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{p.stderr}")
    r = json.loads(p.stdout.strip().splitlines()[-1])
    return {row["seq_len"]: {k: (row[f"{k}_ms"], row[f"{k}_cpu_ms"]) for _, k in VARIANTS}
            for row in r["results"]}


def torch_round(threads, seq_lens, args):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    return {n: {k: ref.time_variant(v, n, args) for v, k in VARIANTS} for n in seq_lens}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--seq-lens", default="50,10")
    p.add_argument("--rounds", type=int, default=5, help="alternating Rust/PyTorch rounds")
    p.add_argument("--iters", type=int, default=20, help="timed iterations per variant")
    p.add_argument("--warmup", type=int, default=4)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--trainer", default=os.path.join(ROOT, "target/release/trainer"))
    args = p.parse_args()
    seq_lens = [int(n) for n in args.seq_lens.split(",")]
    rows = []
    for threads in [int(t) for t in args.threads.split(",")]:
        samples = {}  # (n, variant, side) -> [(wall, cpu)]
        for i in range(args.rounds):
            sides = {"wingman": rust_round(threads, args), "torch": torch_round(threads, seq_lens, args)}
            for side, res in sides.items():
                for n, per in res.items():
                    for k, v in per.items():
                        samples.setdefault((n, k, side), []).append(v)
            load = os.getloadavg()[0]
            print(f"threads {threads} round {i}: " + "; ".join(
                f"n={n} {k} {sides['wingman'][n][k][0]:.1f}/{sides['torch'][n][k][0]:.1f} ms"
                for n in seq_lens for _, k in VARIANTS) + f" (wingman/torch; load {load:.1f})",
                flush=True)
        for n in seq_lens:
            for _, k in VARIANTS:
                med = lambda side, j: statistics.median(s[j] for s in samples[(n, k, side)])
                row = {"threads": threads, "seq_len": n, "variant": k,
                       "wingman_ms": med("wingman", 0), "wingman_cpu_ms": med("wingman", 1),
                       "torch_ms": med("torch", 0), "torch_cpu_ms": med("torch", 1)}
                row["torch_over_wingman"] = row["torch_ms"] / row["wingman_ms"]
                rows.append(row)
    print()
    print(f"{'thr':>3}{'n':>4}  {'variant':<11}{'wingman ms':>11}{'(cpu)':>8}{'torch ms':>10}{'(cpu)':>8}"
          f"{'torch/wingman':>15}")
    for r in rows:
        print(f"{r['threads']:>3}{r['seq_len']:>4}  {r['variant']:<11}{r['wingman_ms']:>11.1f}"
              f"{r['wingman_cpu_ms']:>8.1f}{r['torch_ms']:>10.1f}{r['torch_cpu_ms']:>8.1f}"
              f"{r['torch_over_wingman']:>15.2f}")
    print(json.dumps({"torch": torch.__version__, "batch": args.batch, "iters": args.iters,
                      "rounds": args.rounds, "rows": rows}))


if __name__ == "__main__":
    main()
