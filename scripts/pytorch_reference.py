#!/usr/bin/env python3
"""PyTorch reference of one Shared-TD3 iteration, for a side-by-side run with
`trainer bench update` on the same machine. Not used by CI (PyPI's torch is a large install).

Same networks and steps as trainer/src/rl/shared_td3.rs: LSTM 128 over n lags of 36 features,
MLPs 256x256, actor 7 tanh outputs, twin critics over [x, s_C (63), a (7)], decoder 9 targets
(MSE x3 groups, BCE x2, weights 1, 1, 5, 1.5, 1.5), costs (max of the twin targets, the actor
minimises Q_1), one Adam per step, actor every second iteration, soft target updates.
Windows are unpadded here (torch's LSTM has no per-step mask); the Rust op's cost does not
depend on the padding.

    python3 scripts/pytorch_reference.py --threads 2 --iters 20
"""

import argparse
import copy
import json
import time

import torch
from torch import nn
import torch.nn.functional as F

D_LAG, D_ACTOR, D_CRITIC, D_ACTION, D_TARGET, H = 36, 29, 63, 7, 9, 128


def mlp(d_in, d_out):
    return nn.Sequential(nn.Linear(d_in, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, d_out))


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.lstm = nn.LSTM(D_LAG, H, batch_first=True)

    def forward(self, s_t):  # [B, n, 36] -> [B, 128]
        _, (h, _) = self.lstm(s_t)
        return h[-1]


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.mlp = mlp(H + D_ACTOR, D_ACTION)

    def forward(self, x, s_a):
        return torch.tanh(self.mlp(torch.cat([x, s_a], 1)))


class TwinCritic(nn.Module):
    def __init__(self):
        super().__init__()
        self.q1 = mlp(H + D_CRITIC + D_ACTION, 1)
        self.q2 = mlp(H + D_CRITIC + D_ACTION, 1)

    def forward(self, x, s_c, a):
        z = torch.cat([x, s_c, a], 1)
        return self.q1(z), self.q2(z)


def decoder_loss(y_hat, y):
    b = y.shape[0]
    mse = lambda s: ((y_hat[:, s] - y[:, s]) ** 2).sum() / b
    bce = lambda s: F.binary_cross_entropy_with_logits(y_hat[:, s], y[:, s], reduction="sum") / b
    return 1.0 * mse(slice(0, 3)) + 1.0 * mse(slice(3, 6)) + 5.0 * mse(slice(6, 7)) + 1.5 * bce(
        slice(7, 8)
    ) + 1.5 * bce(slice(8, 9))


class Learner:
    def __init__(self, variant, lr=1e-3):
        self.variant = variant
        self.encoder = Encoder()
        self.actor_encoder = Encoder() if variant == "standard-td3" else None
        self.decoder = mlp(H, D_TARGET) if variant == "shared-td3" else None
        self.actor, self.critic = Actor(), TwinCritic()
        self.t_encoder = copy.deepcopy(self.encoder)
        self.t_actor_encoder = copy.deepcopy(self.actor_encoder)
        self.t_actor, self.t_critic = copy.deepcopy(self.actor), copy.deepcopy(self.critic)
        actor_side = self.actor_encoder or self.encoder
        self.opt_dec = (
            torch.optim.Adam(list(self.encoder.parameters()) + list(self.decoder.parameters()), lr)
            if self.decoder
            else None
        )
        self.opt_critic = torch.optim.Adam(list(self.encoder.parameters()) + list(self.critic.parameters()), lr)
        self.opt_actor = torch.optim.Adam(list(actor_side.parameters()) + list(self.actor.parameters()), lr)
        self.it = 0

    def update(self, b):
        s_t, s_a, s_c, a, cost, ns_t, ns_a, ns_c, done, y = b
        if self.decoder is not None:  # step 1
            loss = decoder_loss(self.decoder(self.encoder(s_t)), y)
            self.opt_dec.zero_grad()
            loss.backward()
            self.opt_dec.step()
        with torch.no_grad():  # step 2: target
            xn = self.t_encoder(ns_t)
            xna = self.t_actor_encoder(ns_t) if self.t_actor_encoder else xn
            an = self.t_actor(xna, ns_a)
            an = (an + (torch.randn_like(an) * 0.2).clamp(-0.5, 0.5)).clamp(-1, 1)
            q1t, q2t = self.t_critic(xn, ns_c, an)
            target = cost + 0.99 * (1 - done) * torch.max(q1t, q2t)
        q1, q2 = self.critic(self.encoder(s_t), s_c, a)
        loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.opt_critic.zero_grad()
        loss.backward()
        self.opt_critic.step()
        if self.it % 2 == 0:  # step 3
            if self.actor_encoder is not None:
                xa = self.actor_encoder(s_t)
                with torch.no_grad():
                    xc = self.encoder(s_t)
            else:
                xa = self.encoder(s_t)
                xc = xa.detach()
            loss = self.critic.q1(torch.cat([xc, s_c, self.actor(xa, s_a)], 1)).mean()
            self.opt_actor.zero_grad()
            loss.backward()
            self.opt_actor.step()
            with torch.no_grad():
                pairs = [(self.t_encoder, self.encoder), (self.t_actor, self.actor), (self.t_critic, self.critic)]
                if self.actor_encoder is not None:
                    pairs.append((self.t_actor_encoder, self.actor_encoder))
                for t, o in pairs:
                    for pt, po in zip(t.parameters(), o.parameters()):
                        pt.mul_(0.995).add_(po, alpha=0.005)
        self.it += 1


def batch(bs, n):
    r = lambda *s: torch.rand(*s) * 2 - 1
    y = r(bs, D_TARGET)
    y[:, 7:] = (y[:, 7:] > 0).float()
    done = (torch.rand(bs, 1) < 0.05).float()
    return (r(bs, n, D_LAG), r(bs, D_ACTOR), r(bs, D_CRITIC), r(bs, D_ACTION), r(bs, 1),
            r(bs, n, D_LAG), r(bs, D_ACTOR), r(bs, D_CRITIC), done, y)


def time_variant(variant, n, args):
    learner, b = Learner(variant), batch(args.batch, n)
    for _ in range(args.warmup):
        learner.update(b)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.iters):
        learner.update(b)
    wall = (time.perf_counter() - t0) * 1e3 / args.iters
    cpu = (time.process_time() - c0) * 1e3 / args.iters  # all threads: insensitive to other load
    return wall, cpu


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--warmup", type=int, default=4)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--seq-lens", default="50,10")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    results = []
    for n in [int(v) for v in args.seq_lens.split(",")]:
        ms = {v: time_variant(v, n, args) for v in ("shared-td3", "no-temporal-decoder", "standard-td3")}
        r = {"seq_len": n, "shared_ms": ms["shared-td3"][0], "no_decoder_ms": ms["no-temporal-decoder"][0],
             "standard_ms": ms["standard-td3"][0], "shared_cpu_ms": ms["shared-td3"][1],
             "no_decoder_cpu_ms": ms["no-temporal-decoder"][1], "standard_cpu_ms": ms["standard-td3"][1]}
        r["shared_over_standard"] = r["shared_ms"] / r["standard_ms"]
        r["no_decoder_over_standard"] = r["no_decoder_ms"] / r["standard_ms"]
        print(f"n={n}: shared {r['shared_ms']:.2f} ms, no-dec {r['no_decoder_ms']:.2f} ms, standard "
              f"{r['standard_ms']:.2f} ms, ratios {r['shared_over_standard']:.2f} / {r['no_decoder_over_standard']:.2f}; "
              f"CPU ms shared {r['shared_cpu_ms']:.1f}, no-dec {r['no_decoder_cpu_ms']:.1f}, standard {r['standard_cpu_ms']:.1f}",
              flush=True)
        results.append(r)
    out = dict(results[0])
    out.update({"torch": torch.__version__, "threads": args.threads, "results": results})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
