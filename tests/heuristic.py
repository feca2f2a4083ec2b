"""A policy of the tiny preset whose weights are set by hand to a greedy heuristic agent (move
along the first heuristic channel that says a move lowers the distance to goal, stay when none
does): it solves some instances and not others, whatever torch's random initialization does.
Shared by the evaluation and fleet tests."""

import torch

from sigma.policy import SigmaPolicy


def heuristic_policy(variant: str = "sigma", memory: bool = False) -> SigmaPolicy:
    """The hand-set heuristic agent. `memory=True` half opens its GRU's update gate, so that
    h = (tanh(W s) + h_prev) / 2: an agent moves only once the same heuristic channel has said
    so two steps running (and its memory of earlier steps counts)."""
    policy = SigmaPolicy.from_preset("tiny", variant=variant)
    net, c = policy.network, policy.config
    k = c.fov - 2  # the encoder's first convolution has no padding: 9 x 9 -> 7 x 7
    centre = (k // 2) * k + k // 2
    hidden = c.hidden_dim
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        for ch in range(4):  # heuristic channels 2..5 (up, down, left, right) -> features 0..3
            net.encoder[0].weight[ch, 2 + ch, 1, 1] = 1.0
            net.encoder[-3].weight[ch, ch, 0, 0] = 1.0
            net.recurrent.weight_ih[2 * hidden + ch, ch * k * k + centre] = 3.0
            net.advantage.weight[1 + ch, ch] = 1.0
        # update gate shut: h = tanh(W s); or half open: the memory matters
        net.recurrent.bias_ih[hidden:2 * hidden] = 0.0 if memory else -20.0
        net.communication.update.bias_ih[hidden:2 * hidden] = 20.0  # messages change nothing
        net.advantage.bias[0] = 0.5  # stay unless a heuristic channel says move
    policy.weights_changed()
    return policy
