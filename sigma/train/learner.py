"""The learner: SIGMA's loss, L = L_Q + Lambda * l_sec (+ the DQfD margin term when training
with demonstrations), and one optimizer step. The whole update reads top to bottom in
`Learner.update`.

L_Q   double DQN on n-step returns, Huber, weighted by prioritized-replay importance weights
l_sec global-section loss over every agent of the sequence's last trained step
L_E   max_a [Q(s, a) + margin * (a != a_E)] - Q(s, a_E), on transitions with an expert label
      (the expert's own episodes, and the states DAgger actors visited)

With `objective: imitation` the update is `Learner.imitate` instead: cross-entropy of the
Q-head (as logits) against the expert's labels, plus Lambda * l_sec; no TD term. With
`imitation_ties` a label is a set (the expert's tied moves) and the term is -log of its
probability, -log sum_{a in set} softmax(Q)_a. `imitation_blocked_weight` weighs the blocked
agent-steps (another agent in a cell one step closer to the goal), where yielding is decided;
`imitation_outranked_weight` those of them where every blocker outranks the agent.

The trained transitions are each sample's focus agent (the authors' way) or, with
`train_all_agents`, every real agent at the sample's trained step.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from sigma.device import resolve_device
from sigma.grid import blocked, outranked
from sigma.policy import SigmaNetwork, fov_mask, section_loss
from sigma.policy.packed import onednn_available

from .config import TrainConfig
from .replay import Batch


def _tensor(a: np.ndarray) -> torch.Tensor:
    # Batches that crossed a process boundary may arrive read-only; torch wants its own.
    return torch.from_numpy(a if a.flags.writeable else a.copy())


def build_network(cfg: TrainConfig) -> SigmaNetwork:
    return SigmaNetwork(cfg.network_config)


def unroll(net: SigmaNetwork, obs: torch.Tensor, pos: torch.Tensor, valid: torch.Tensor,
           last: torch.Tensor, first_trained: torch.Tensor | None = None,
           bf16_encoder: bool = False):
    """Run the network over sequences up to step `last[b]` of each: obs (B, L, N, ...) ->
    q (B, L', N, 5), M(s) (B, L', N, R) with L' = max(last) + 1. The GRU starts from zeros at
    each sequence's first step (the first steps are burn-in). Steps before `first_trained[b]`
    are encoded without gradient (R2D2's burn-in: they only warm up the GRU), and
    `bf16_encoder` runs the convolutions in bfloat16 autocast (weights stay float32)."""
    length = int(last.max()) + 1
    obs, pos = obs[:, :length], pos[:, :length]
    b, _, n = obs.shape[:3]
    steps = torch.arange(length, device=obs.device)[None, :, None]
    # Encode only real agents at steps that matter: padding is most of a curriculum batch.
    needed = valid[:, None, :] & (steps <= last[:, None, None])
    stalks = torch.zeros(b, length, n, net.config.stalk_dim, device=obs.device)
    with torch.autocast(obs.device.type, dtype=torch.bfloat16, enabled=bf16_encoder):
        if first_trained is not None and torch.is_grad_enabled():
            warm = needed & (steps < first_trained[:, None, None])
            with torch.no_grad():
                stalks[warm] = net.encode_images(obs[warm].float()).float()
            needed = needed & ~warm
        stalks[needed] = net.encode_images(obs[needed].float()).float()
    hidden = None
    qs, ms = [], []
    for t in range(length):  # over time; agents and batch are tensor dimensions
        q, hidden, m, _ = net.step(obs[:, t], pos[:, t], hidden, valid, stalk=stalks[:, t])
        qs.append(q)
        ms.append(m)
    return torch.stack(qs, 1), torch.stack(ms, 1)


def uses_bf16(train_precision: str) -> bool:
    """'bfloat16' and 'float32' as they say; 'auto': bfloat16 where the CPU computes it natively
    (oneDNN's bf16 kernels: AMX or AVX-512 BF16), float32 elsewhere, where emulated bfloat16
    made training six times slower (the experiments README, 2026-12-18)."""
    if train_precision == "auto":
        return onednn_available(torch.bfloat16)
    return train_precision == "bfloat16"


class Learner:
    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        """Where the networks and every batch's tensors live (`TrainConfig.device`)."""
        self.bf16 = uses_bf16(cfg.train_precision) if self.device.type == "cpu" \
            else cfg.train_precision == "bfloat16"
        """The encoder in bfloat16 autocast (`train_precision`, 'auto' resolved here)."""
        self.net = build_network(cfg).to(self.device)
        self.target = copy.deepcopy(self.net)
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.scheduler = torch.optim.lr_scheduler.MultiStepLR(
            self.optimizer, milestones=list(cfg.lr_milestones), gamma=0.5)
        self.updates = 0

    def _t(self, a: np.ndarray) -> torch.Tensor:
        """A batch array as a tensor on the learner's device."""
        return _tensor(a).to(self.device, non_blocking=True)

    def update(self, batch: Batch) -> tuple[np.ndarray, dict]:
        """One gradient step. Returns (|TD errors| for the priorities, stats)."""
        with torch.device(self.device):  # every tensor the step makes, where the weights are
            if self.cfg.objective == "imitation":
                return self.imitate(batch)
            return self._td_update(batch)

    def _td_update(self, batch: Batch) -> tuple[np.ndarray, dict]:
        cfg = self.cfg
        obs, pos, valid = self._t(batch.obs), self._t(batch.pos), self._t(batch.valid)
        rows = torch.arange(obs.shape[0])
        t_idx, n_idx, action = self._t(batch.t_index), self._t(batch.n_index), self._t(batch.action)

        bf16 = self.bf16
        q_seq, m_seq = unroll(self.net, obs, pos, valid, n_idx,
                              t_idx if cfg.burn_in_no_grad else None, bf16)
        with torch.no_grad():
            q_target_seq, _ = unroll(self.target, obs, pos, valid, n_idx, bf16_encoder=bf16)
        if cfg.train_all_agents:  # every real agent at the trained step
            trained, action = valid, self._t(batch.actions)
            ret = self._t(batch.returns)
        else:  # the focus agent (agent 0 of every sample) only
            trained = torch.zeros_like(valid)
            trained[:, 0] = True
            action, ret = action[:, None].expand_as(valid), self._t(batch.ret)[:, None]
        q = q_seq[rows, t_idx]  # (B, N, 5)
        q_taken = q.gather(2, action[..., None])[..., 0]
        with torch.no_grad():
            best_next = q_seq[rows, n_idx].argmax(-1, keepdim=True)  # double DQN
            q_next = q_target_seq[rows, n_idx].gather(2, best_next)[..., 0]
            y = ret + self._t(batch.discount)[:, None] * q_next
        td = q_taken - y
        weights = self._t(batch.weights).to(torch.float32)[:, None].expand_as(td)
        huber = F.huber_loss(q_taken, y, reduction="none", delta=cfg.huber_kappa)
        loss_q = (weights * huber)[trained].mean()

        # (B, N, R): every agent's M(s) at the trained step
        l_sec, loss = self._with_section_loss(loss_q, m_seq[rows, t_idx], pos[rows, t_idx], valid)

        demo = self._t(batch.demo)[:, None] & trained
        loss_e = torch.zeros(())
        if demo.any() and cfg.demo_weight > 0:
            # The expert's action: the taken one in expert episodes, the label in DAgger's.
            label = self._t(batch.labels)
            if not cfg.train_all_agents:
                label = label[:, :1].expand_as(valid)
            margin = torch.full_like(q, cfg.demo_margin).scatter(2, label[..., None], 0.0)
            q_expert = q.gather(2, label[..., None])[..., 0]
            loss_e = ((q + margin).max(-1).values - q_expert)[demo].mean()
            loss = loss + cfg.demo_weight * loss_e

        grad_norm = self._step(loss)
        if self.updates % cfg.target_update_every == 0:
            self.target.load_state_dict(self.net.state_dict())
        stats = {"loss": loss.item(), "loss_q": loss_q.item(), "l_sec": l_sec.item(),
                 "loss_demo": loss_e.item(), "q": q_taken[trained].mean().item(),
                 "grad_norm": float(grad_norm)}
        return td[:, 0].detach().abs().cpu().numpy(), stats  # priorities: the sampled transition

    def imitate(self, batch: Batch) -> tuple[np.ndarray, dict]:
        """One supervised step on the expert's labels at every trained step of each sequence
        (its steps up to the sampled one, less `imitation_burn_in` warm-up steps where it does
        not start at the episode's start): every labelled agent there, or only the focus agent
        without `train_all_agents`. Returns (each sample's focus-agent cross-entropy at its
        sampled step, for the priorities; stats)."""
        cfg = self.cfg
        obs, pos, valid = self._t(batch.obs), self._t(batch.pos), self._t(batch.valid)
        rows = torch.arange(obs.shape[0])
        t_idx = self._t(batch.t_index)
        first = torch.where(self._t(batch.seq_start) == 0, 0,
                            torch.clamp(torch.full_like(t_idx, cfg.imitation_burn_in), max=t_idx))
        q_seq, m_seq = unroll(self.net, obs, pos, valid, t_idx,
                              first if cfg.burn_in_no_grad else None, self.bf16)
        length = q_seq.shape[1]
        label = self._t(batch.step_labels)[:, :length]  # (B, L', N)
        steps = torch.arange(length)[None, :, None]
        trained = (label >= 0) & (steps >= first[:, None, None]) & (steps <= t_idx[:, None, None])
        trained &= valid[:, None, :]
        if not cfg.train_all_agents:
            trained &= (torch.arange(valid.shape[1]) == 0)[None, None]
        right = F.one_hot(label.clamp(min=0), 5).bool()  # (B, L', N, 5): the accepted actions
        if cfg.imitation_ties and batch.step_ties is not None:
            ties = self._t(batch.step_ties)[:, :length]
            right |= ((ties[..., None] >> torch.arange(5)) & 1).bool()
        # -log of the accepted actions' probability: the cross-entropy where the label is alone
        log_p = F.log_softmax(q_seq.float(), dim=-1)
        ce = -torch.logsumexp(log_p.masked_fill(~right, float("-inf")), dim=-1)
        stuck = blocked(obs[:, :length])  # (B, L', N)
        weight = torch.where(stuck, cfg.imitation_blocked_weight, 1.0)
        ahead = outranked(obs[:, :length]) if cfg.imitation_outranked_weight != 1 else None
        if ahead is not None:
            weight = torch.where(ahead, weight * cfg.imitation_outranked_weight, weight)
        weight = weight[trained]
        loss_e = (ce[trained] * weight).sum() / weight.sum() if trained.any() \
            else q_seq.sum() * 0.0
        l_sec, loss = self._with_section_loss(loss_e, m_seq[rows, t_idx], pos[rows, t_idx], valid)
        grad_norm = self._step(loss)
        with torch.no_grad():
            best = q_seq.argmax(-1)
            agree = (best == label)[trained].float().mean() if trained.any() \
                else torch.zeros(())
            hit = right.gather(-1, best[..., None])[..., 0]  # the greedy action is accepted
            agree_set = hit[trained].float().mean() if trained.any() else torch.zeros(())
            agree_blocked = hit[trained & stuck].float().mean() if (trained & stuck).any() \
                else torch.full((), float("nan"))
        stats = {"loss": loss.item(), "loss_demo": loss_e.item(), "l_sec": l_sec.item(),
                 "agree": agree.item(), "labels": int(trained.sum()),
                 **({"agree_ties": agree_set.item()} if cfg.imitation_ties else {}),
                 "agree_blocked": agree_blocked.item(),
                 "blocked": float((trained & stuck).sum() / trained.sum().clamp(min=1)),
                 **({"outranked": float((trained & ahead).sum() / trained.sum().clamp(min=1)),
                     "agree_outranked": hit[trained & ahead].float().mean().item()
                     if (trained & ahead).any() else float("nan")}
                    if ahead is not None else {}),
                 "grad_norm": float(grad_norm)}
        return ce[rows, t_idx, 0].detach().cpu().numpy(), stats

    def _with_section_loss(self, loss: torch.Tensor, restriction: torch.Tensor,
                           pos: torch.Tensor, valid: torch.Tensor
                           ) -> tuple[torch.Tensor, torch.Tensor]:
        """(l_sec over every agent at the trained step, loss + Lambda * l_sec where the variant
        trains the section loss that way)."""
        net_cfg = self.net.config
        neighbours = fov_mask(pos, net_cfg.obs_radius, valid)
        l_sec = section_loss(restriction, neighbours, valid)
        if net_cfg.uses_section_loss and not net_cfg.section_in_q:
            loss = loss + net_cfg.section_weight * l_sec
        return l_sec, loss

    def _step(self, loss: torch.Tensor) -> float:
        """One optimizer step on `loss` (gradients clipped); returns the gradient norm."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.grad_clip)
        self.optimizer.step()
        self.scheduler.step()
        self.updates += 1
        return float(grad_norm)

    def state_dict(self) -> dict:
        return {"net": self.net.state_dict(), "target": self.target.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.updates = int(state["updates"])
