"""``Policy.to_torch()``: the actor as a PyTorch module, from the documented tensors.

Written from docs/policy-format.md's forward pass; PyTorch is optional and not installed in CI,
so this file is exercised by users, not by the test suite.
"""

from __future__ import annotations

import re


def actor_module(tensors, metadata, prefix: str, bound: float):
    import torch
    from torch import nn

    activations = {"relu6": nn.ReLU6, "relu": nn.ReLU, "tanh": nn.Tanh}
    act_name = metadata.get("activation", "relu6")
    if act_name not in activations:
        raise ValueError(f"unknown activation {act_name!r} in the policy's metadata")
    hidden = sorted(
        int(m.group(1))
        for name in tensors
        for m in [re.fullmatch(rf"{prefix}\.actor\.hidden(\d+)\.weight", name)]
        if m
    )

    def linear(name: str) -> nn.Linear:
        w = torch.from_numpy(tensors[f"{prefix}.actor.{name}.weight"].copy())
        b = torch.from_numpy(tensors[f"{prefix}.actor.{name}.bias"].copy())
        layer = nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            layer.weight.copy_(w)
            layer.bias.copy_(b)
        return layer

    layers = []
    for k in hidden:
        layers += [linear(f"hidden{k}"), activations[act_name]()]
    body = nn.Sequential(*layers)
    # PPO's actor (a `{prefix}.log_std` tensor): a linear mean, clipped to the bound when
    # played, a free log σ, and the observation normaliser (`{prefix}.obs_norm.*`) in front.
    log_std = tensors.get(f"{prefix}.log_std")
    linear_head = log_std is not None
    mu = linear("mu")
    sigma = None if linear_head else linear("sigma")
    norm = None
    if f"{prefix}.obs_norm.mean" in tensors:
        mean = torch.from_numpy(tensors[f"{prefix}.obs_norm.mean"].astype("float64"))
        var = torch.from_numpy(tensors[f"{prefix}.obs_norm.var"].astype("float64"))
        clip = float(metadata[f"{prefix}.obs_norm.clip"])
        norm = (mean, torch.sqrt(var + 1e-8), clip)
    sigma_floor = float(metadata.get("sigma_floor", "1e-4"))
    # An asymmetric action box (metadata action_low/action_high, protagonist only): the policy
    # acts in [-1, 1] and forward() maps that onto the box, as ara3c does.
    box = None
    if prefix == "protagonist" and "action_low" in metadata and "action_high" in metadata:
        low = [float(v) for v in metadata["action_low"].split(",")]
        high = [float(v) for v in metadata["action_high"].split(",")]
        if not (all(h == high[0] for h in high) and all(l == -high[0] for l in low)):
            box = (torch.tensor(low), torch.tensor(high))

    class Actor(nn.Module):
        """μ(s) = bound · tanh(W_mu h + b_mu) (PPO: W_mu h + b_mu clipped to ±bound, h read
        through the observation normaliser), mapped onto an asymmetric action box;
        ``distribution(obs)`` gives N(μ, σ²) in the policy's own units."""

        def __init__(self):
            super().__init__()
            self.body, self.mu, self.sigma = body, mu, sigma
            self.bound = float(bound)

        def features(self, obs):
            if norm is not None:
                mean, std, clip = norm
                obs = ((obs.double() - mean) / std).clamp(-clip, clip).float()
            return self.body(obs)

        def mean(self, h):
            if linear_head:
                return self.mu(h)
            return self.bound * torch.tanh(self.mu(h))

        def forward(self, obs):
            a = self.mean(self.features(obs)).clamp(-self.bound, self.bound)
            if box is None:
                return a
            low, high = box
            return low + (a.clamp(-1.0, 1.0) + 1.0) * 0.5 * (high - low)

        def distribution(self, obs):
            h = self.features(obs)
            mean = self.mean(h)
            if linear_head:
                std = torch.exp(torch.from_numpy(log_std.copy())).expand_as(mean)
            else:
                std = nn.functional.softplus(self.sigma(h)) + sigma_floor
            return torch.distributions.Normal(mean, std)

    return Actor().eval()
