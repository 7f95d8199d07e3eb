#!/usr/bin/env python3
"""Independent reader of ara3c policy files (docs/policy-format.md), standard library only.

Usage: python3 tests/policy_reader.py POLICY_FILE < obs.jsonl

Each input line is a JSON list (one observation); each output line is a JSON object with the
protagonist's `mu`, `sigma` (lists) and `value` (number), and `adv_mu`, `adv_sigma`, `adv_value`
when the file holds an adversary. Arithmetic is float64; weights are the file's f32 values.
"""

import array
import json
import math
import struct
import sys

SIGMA_FLOOR = 1e-4


def read_safetensors(path):
    """Returns (tensors, metadata): tensors maps name -> (shape, flat list of floats)."""
    with open(path, "rb") as f:
        blob = f.read()
    if len(blob) < 8:
        raise ValueError("file too short for a safetensors header")
    (n,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + n].decode("utf-8"))
    data = blob[8 + n :]
    metadata = header.pop("__metadata__", {}) or {}
    tensors = {}
    for name, info in header.items():
        if info["dtype"] != "F32":
            raise ValueError("tensor %s has dtype %s, expected F32" % (name, info["dtype"]))
        start, end = info["data_offsets"]
        shape = info["shape"]
        count = 1
        for d in shape:
            count *= d
        if end - start != 4 * count:
            raise ValueError("tensor %s: byte length does not match its shape" % name)
        values = array.array("f")
        values.frombytes(data[start:end])
        if sys.byteorder != "little":
            values.byteswap()
        tensors[name] = (shape, values.tolist())
    return tensors, metadata


def relu6(x):
    return min(max(x, 0.0), 6.0)


def relu(x):
    return max(x, 0.0)


ACTIVATIONS = {"relu6": relu6, "relu": relu, "tanh": math.tanh}


def softplus(z):
    return max(z, 0.0) + math.log1p(math.exp(-abs(z)))


def linear(tensors, prefix, x):
    wshape, w = tensors[prefix + ".weight"]
    bshape, b = tensors[prefix + ".bias"]
    out_dim, in_dim = wshape
    if bshape != [out_dim] or len(x) != in_dim:
        raise ValueError("layer %s: shapes %s / %s do not fit input %d" % (prefix, wshape, bshape, len(x)))
    return [b[o] + sum(w[o * in_dim + i] * x[i] for i in range(in_dim)) for o in range(out_dim)]


def trunk(tensors, net, act, x):
    """Hidden layers hidden0, hidden1, ... each followed by the activation."""
    l = 0
    while "%s.hidden%d.weight" % (net, l) in tensors:
        x = [act(v) for v in linear(tensors, "%s.hidden%d" % (net, l), x)]
        l += 1
    return x


def normalised(tensors, meta, agent, obs):
    """The observation through the agent's normaliser (PPO's), if it has one."""
    if agent + ".obs_norm.mean" not in tensors:
        return obs
    _, mean = tensors[agent + ".obs_norm.mean"]
    _, var = tensors[agent + ".obs_norm.var"]
    clip = float(meta[agent + ".obs_norm.clip"])
    return [
        min(max((o - m) / math.sqrt(v + 1e-8), -clip), clip) for o, m, v in zip(obs, mean, var)
    ]


def agent_outputs(tensors, meta, agent, act, obs):
    bound = float(meta[agent + ".action_bound"])
    obs = normalised(tensors, meta, agent, obs)
    # Networks read f32 values.
    obs = [struct.unpack("<f", struct.pack("<f", v))[0] for v in obs]
    h = trunk(tensors, agent + ".actor", act, obs)
    if agent + ".log_std" in tensors:
        # A linear head (PPO): the mean as played, clipped to the bound; σ = exp(log σ).
        mu = [min(max(z, -bound), bound) for z in linear(tensors, agent + ".actor.mu", h)]
        sigma = [math.exp(l) for l in tensors[agent + ".log_std"][1]]
    else:
        mu = [bound * math.tanh(z) for z in linear(tensors, agent + ".actor.mu", h)]
        sigma = [softplus(z) + SIGMA_FLOOR for z in linear(tensors, agent + ".actor.sigma", h)]
    hc = trunk(tensors, agent + ".critic", act, obs)
    (value,) = linear(tensors, agent + ".critic.value", hc)
    return mu, sigma, value


def main():
    if len(sys.argv) != 2:
        sys.stderr.write("usage: python3 policy_reader.py POLICY_FILE < obs.jsonl\n")
        return 2
    tensors, meta = read_safetensors(sys.argv[1])
    if meta.get("format") != "ara3c-policy" or meta.get("format_version") != "1":
        sys.stderr.write("not an ara3c policy file, version 1\n")
        return 1
    act = ACTIVATIONS[meta["activation"]]
    has_adversary = "adversary.actor.mu.weight" in tensors
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        # Observations are cast to f32 before the network sees them.
        obs = [struct.unpack("<f", struct.pack("<f", float(v)))[0] for v in json.loads(line)]
        mu, sigma, value = agent_outputs(tensors, meta, "protagonist", act, obs)
        row = {"mu": mu, "sigma": sigma, "value": value}
        if has_adversary:
            amu, asigma, avalue = agent_outputs(tensors, meta, "adversary", act, obs)
            row.update({"adv_mu": amu, "adv_sigma": asigma, "adv_value": avalue})
        sys.stdout.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
