"""The SIGMA network computed one agent at a time with explicit neighbour loops: the
unvectorized statement the batched `SigmaNetwork.step` must agree with."""

from __future__ import annotations

import math

import torch


def reference_step(net, obs, pos, hidden=None):
    """obs (n, 6, k, k), pos (n, 2) -> (q (n, 5), hidden (n, H)) for one scene."""
    c = net.config
    n = obs.shape[0]
    stalks = [net.encoder(obs[i : i + 1])[0] for i in range(n)]
    h = []
    for i in range(n):
        prev = None if hidden is None else hidden[i : i + 1]
        h.append(net.recurrent(stalks[i][None], prev)[0])
    # Who talks to whom: in the field of view, then the nearest max_comm_agents (self included).
    neighbours = []
    for i in range(n):
        seen = [j for j in range(n)
                if abs(int(pos[i, 0]) - int(pos[j, 0])) <= c.obs_radius
                and abs(int(pos[i, 1]) - int(pos[j, 1])) <= c.obs_radius]
        seen.sort(key=lambda j: ((int(pos[i, 0]) - int(pos[j, 0])) ** 2
                                 + (int(pos[i, 1]) - int(pos[j, 1])) ** 2, j))
        neighbours.append(seen[: c.max_comm_agents])
    comm = net.communication
    for _ in range(c.comm_rounds):
        new_h = []
        for i in range(n):
            if len(neighbours[i]) <= 1:
                new_h.append(h[i])
                continue
            heads = []
            for head in range(c.comm_heads):
                sl = slice(head * c.comm_head_dim, (head + 1) * c.comm_head_dim)
                q_i = comm.query(h[i])[sl]
                scores = torch.stack([comm.query.weight.new_tensor(0.0)
                                      + (q_i * comm.key(h[j])[sl]).sum() / math.sqrt(c.comm_head_dim)
                                      for j in neighbours[i]])
                weights = torch.softmax(scores, dim=0)
                heads.append(sum(w * comm.value(h[j])[sl] for w, j in zip(weights, neighbours[i],
                                                                          strict=True)))
            message = comm.out(torch.cat(heads))
            new_h.append(comm.update(message[None], h[i][None])[0])
        h = new_h
    q = []
    for i in range(n):
        m = net.restriction_map(stalks[i])
        adv_in = torch.cat((h[i], m)) if c.restriction_in_advantage else h[i]
        adv = net.advantage(adv_in)
        q.append(net.value(h[i]) + adv - adv.mean())
    return torch.stack(q), torch.stack(h)
