#!/usr/bin/env python3
"""The PyTorch twin of torl-rl's learner update (rl/src/refiner/mod.rs, Refiner::update), for speed
comparisons with `torl_rl::learner_bench::bench_learner`.

Same update: actor c -> hidden x actor_layers (ReLU) -> A, tanh; twin task critics and (unless
--no-ic) twin IC critics [c; a] -> hidden x critic_layers (ReLU) -> 1, each with an EMA target,
and a target actor. Per learner step: the critic step (sum of the MSE losses to y_task and y_ic,
targets from the target networks at c' with the target actor's chunk, clipped to the reachable
value range [0, 1] / [-c_int, 1], no grad), Adam; every
--actor-every steps the actor step (eq. 4: lambda_bc mean sum ||a_phi - a_bc||^2
- lambda_task mean min Q_task(c, a_phi) + lambda_ic mean [min Q_ic(c, a_ref) - min Q_ic(c, a_phi)]_+,
critic weights frozen), Adam, and the target-actor EMA; the target-critic EMA every step.
Fixed random inputs, reused every step. One thread (torch.set_num_threads(1)) unless --threads.

Prints one JSON line: {"updates_per_s": ..., "cpu_updates_per_s": ..., sizes ...}.
"""

import argparse
import json
import time

import torch
from torch import nn


def mlp(inp, hidden, layers, out):
    dims = [inp] + [hidden] * layers
    mods = []
    for a, b in zip(dims[:-1], dims[1:]):
        mods += [nn.Linear(a, b), nn.ReLU()]
    mods.append(nn.Linear(dims[-1], out))
    return nn.Sequential(*mods)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--context-dim", type=int, default=329)
    p.add_argument("--action-dim", type=int, default=70)
    p.add_argument("--hidden", type=int, default=256)
    p.add_argument("--actor-layers", type=int, default=4)
    p.add_argument("--critic-layers", type=int, default=4)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--updates", type=int, default=100)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--actor-every", type=int, default=2)
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--chunk-len", type=int, default=10)
    p.add_argument("--intervention-cost", type=float, default=1.0)
    p.add_argument("--no-ic", action="store_true", help="the no-ic variant: 2 critics, no hinge")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    C, A, B = a.context_dim, a.action_dim, a.batch
    ncrit = 2 if a.no_ic else 4
    gk = a.gamma ** a.chunk_len

    actor = mlp(C, a.hidden, a.actor_layers, A)
    critics = nn.ModuleList(mlp(C + A, a.hidden, a.critic_layers, 1) for _ in range(ncrit))
    actor_t = mlp(C, a.hidden, a.actor_layers, A)
    actor_t.load_state_dict(actor.state_dict())
    critics_t = nn.ModuleList(mlp(C + A, a.hidden, a.critic_layers, 1) for _ in range(ncrit))
    critics_t.load_state_dict(critics.state_dict())
    for prm in list(actor_t.parameters()) + list(critics_t.parameters()):
        prm.requires_grad_(False)
    kw = dict(lr=a.lr, betas=(0.9, 0.999), eps=1e-8)
    try:
        opt_a = torch.optim.Adam(actor.parameters(), fused=True, **kw)
        opt_c = torch.optim.Adam(critics.parameters(), fused=True, **kw)
    except (RuntimeError, TypeError):
        opt_a = torch.optim.Adam(actor.parameters(), **kw)
        opt_c = torch.optim.Adam(critics.parameters(), **kw)

    c = torch.rand(B, C) * 2 - 1
    c2 = torch.rand(B, C) * 2 - 1
    a_data = torch.rand(B, A) * 2 - 1
    a_ref = torch.rand(B, A) * 2 - 1
    a_bc = torch.rand(B, A) * 2 - 1
    r = torch.rand(B, 1)
    d = (torch.rand(B, 1) < 0.1).float()
    m = (torch.rand(B, 1) < 0.1).float()

    crit_params = list(critics.parameters())
    ema_pairs = (
        [p for p in critics_t.parameters()],
        [p for p in critics.parameters()],
        [p for p in actor_t.parameters()],
        [p for p in actor.parameters()],
    )

    def twin(nets, x):
        return torch.min(nets[0](x), nets[1](x))

    step = [0]

    def update():
        with torch.no_grad():
            x2 = torch.cat([c2, torch.tanh(actor_t(c2))], 1)
            y_task = r + (1 - d) * gk * twin(critics_t[0:2], x2).clamp(0.0, 1.0)
            if not a.no_ic:
                y_ic = r - a.intervention_cost * m + (1 - d) * (1 - m) * gk * twin(critics_t[2:4], x2).clamp(-a.intervention_cost, 1.0)
        x = torch.cat([c, a_data], 1)
        qs = [q(x) for q in critics]
        loss = ((qs[0] - y_task) ** 2).mean() + ((qs[1] - y_task) ** 2).mean()
        if not a.no_ic:
            loss = loss + ((qs[2] - y_ic) ** 2).mean() + ((qs[3] - y_ic) ** 2).mean()
        opt_c.zero_grad(set_to_none=True)
        loss.backward()
        opt_c.step()
        step[0] += 1
        if step[0] % a.actor_every == 0:
            for prm in crit_params:
                prm.requires_grad_(False)
            a_phi = torch.tanh(actor(c))
            xp = torch.cat([c, a_phi], 1)
            la = ((a_phi - a_bc) ** 2).sum(1).mean() - twin(critics[0:2], xp).mean()
            if not a.no_ic:
                with torch.no_grad():
                    q_ref = twin(critics[2:4], torch.cat([c, a_ref], 1))
                la = la + torch.relu(q_ref - twin(critics[2:4], xp)).mean()
            opt_a.zero_grad(set_to_none=True)
            la.backward()
            opt_a.step()
            for prm in crit_params:
                prm.requires_grad_(True)
            with torch.no_grad():
                torch._foreach_lerp_(ema_pairs[2], ema_pairs[3], a.tau)
        with torch.no_grad():
            torch._foreach_lerp_(ema_pairs[0], ema_pairs[1], a.tau)

    for _ in range(a.warmup):
        update()
    t0, p0 = time.perf_counter(), time.process_time()
    for _ in range(a.updates):
        update()
    wall, cpu = time.perf_counter() - t0, time.process_time() - p0
    print(
        json.dumps(
            {
                "updates_per_s": a.updates / wall,
                "cpu_updates_per_s": a.updates / cpu if cpu > 0 else None,
                "updates": a.updates,
                "warmup": a.warmup,
                "context_dim": C,
                "action_dim": A,
                "hidden": a.hidden,
                "actor_layers": a.actor_layers,
                "critic_layers": a.critic_layers,
                "batch": B,
                "critics": ncrit,
                "backend": f"torch-{torch.__version__}",
                "threads": a.threads,
            }
        )
    )


if __name__ == "__main__":
    main()
