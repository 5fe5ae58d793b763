"""TarMAC, CommNet and IC3Net against numpy implementations of their messages, and IC3Net's gate.

The numpy reference is written from ``traffic_junction.md`` §2.1–3 (CommNet's
mean of the other live agents' previous hidden states, IC3Net's gate on both
ends, TarMAC's soft attention over live senders including self), with explicit
loops over receivers and senders, in float64.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

N, OBS, ACT = 4, 5, 3


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _linear(p, x):
    return x @ p["kernel"] + p["bias"]


def _lstm(p, x, h, c):
    units = h.shape[1]
    h_new, c_new = np.zeros_like(h), np.zeros_like(c)
    for i in range(x.shape[0]):
        z = _linear(p, np.concatenate([x[i], h[i]]))
        gi, gj, gf, go = (z[k * units : (k + 1) * units] for k in range(4))
        c_new[i] = _sigmoid(gf + 1.0) * c[i] + _sigmoid(gi) * np.tanh(gj)
        h_new[i] = _sigmoid(go) * np.tanh(c_new[i])
    return h_new, c_new


def _tarmac_message(p, h, alive):
    d_k = p["query"]["kernel"].shape[1]
    q, k, v = _linear(p["query"], h), _linear(p["signature"], h), _linear(p["value"], h)
    n = h.shape[0]
    attention, message = np.zeros((n, n)), np.zeros((n, v.shape[1]))
    for i in range(n):
        senders = [j for j in range(n) if alive[i] and alive[j]]
        if not senders:
            continue
        s = np.array([q[i] @ k[j] for j in senders]) / np.sqrt(d_k)
        e = np.exp(s - s.max())
        attention[i, senders] = e / e.sum()
        message[i] = sum(attention[i, j] * v[j] for j in senders)
    return message, attention


def _commnet_message(h, alive, gate, pool="mean"):
    n = h.shape[0]
    message = np.zeros_like(h)
    for i in range(n):
        others = [j for j in range(n) if j != i and alive[j]]
        if not (alive[i] and others):
            continue
        if pool == "max":
            talking = [gate[j] * h[j] for j in others if gate[j] > 0]
            message[i] = gate[i] * np.max(talking, axis=0) if talking else 0.0
        else:
            total = sum(gate[j] * h[j] for j in others)
            message[i] = gate[i] * total / (len(others) if pool == "mean" else 1)
    return message


def numpy_message_lstm_step(p, kind, h, c, obs, alive, gate, rounds, pool="mean"):
    """One step of TarMAC (``kind="tarmac"``) or CommNet/IC3Net (``"commnet"``, gates ``[N]``)."""
    x = np.maximum(_linear(p["core"]["encoder"]["dense"], obs), 0.0)
    attention = None
    for r in range(rounds):
        if kind == "tarmac":
            message, attention = _tarmac_message(p["message"], h, alive)
        else:
            message = _commnet_message(h, alive, gate, pool)
        # CommNet/IC3Net: one C per pass (C_k); TarMAC: one C shared by the rounds
        proj = p.get(f"message_proj_{r}", p["message_proj"]) if r else p["message_proj"]
        h, c = _lstm(p["core"]["lstm"]["gates"], x + _linear(proj, message), h, c)
    out = dict(h=h, c=c, logits=_linear(p["logits"], h), value=_linear(p["value"], h)[:, 0])
    if attention is not None:
        out["attention"] = attention
    if "gate" in p:
        out["gate_logits"] = _linear(p["gate"], h)
        out["gate"] = (out["gate_logits"][:, 1] > out["gate_logits"][:, 0]).astype(float)
    return out


@pytest.mark.parametrize("key", ["tarmac", "commnet", "ic3net:gumbel", "ic3net:sample", "ic3net:always"])
def test_message_models_match_numpy(harness, key):
    hz = harness(key)
    cfg = hz.model.config
    kind = "tarmac" if hz.model.name == "tarmac" else "commnet"
    rounds = getattr(cfg, "rounds", 1)
    p64 = jax.tree.map(lambda x: np.asarray(x, np.float64), hz.params)
    carry = hz.random_carry((), 11)
    for step, alive in enumerate([np.array([1, 0, 1, 1], bool), np.array([1, 1, 1, 1], bool)]):
        obs = np.random.default_rng(12 + step).normal(size=(N, OBS))
        if getattr(cfg, "gate", None) == "learned":
            gate = np.asarray(carry.gate, np.float64)
        else:  # CommNet, and IC3Net with gate="always"
            gate = np.ones(N)
        h, c = np.asarray(carry.h, np.float64), np.asarray(carry.c, np.float64)
        ref = numpy_message_lstm_step(p64, kind, h, c, obs, alive, gate, rounds)
        carry, out = hz.step(hz.params, carry, jnp.asarray(obs, jnp.float32), jnp.asarray(alive), None, train=False)
        got = {k: v for k, v in vars(out).items() if v is not None and k != "gate_log_prob"}
        got.update(h=carry.h, c=carry.c)
        if getattr(cfg, "gate", None) == "always":
            got.pop("gate")
            np.testing.assert_array_equal(out.gate, np.ones(N))
        assert set(got) == set(ref), (sorted(got), sorted(ref))
        for name, value in got.items():
            np.testing.assert_allclose(
                np.asarray(value), ref[name], atol=1e-5, rtol=1e-5, err_msg=f"step {step} {name}"
            )


@pytest.mark.parametrize("name", ["commnet", "ic3net"])
def test_commnet_passes_match_numpy(name):
    """IC3Net's ``comm_passes`` = 2: the LSTM steps twice per env step, each pass
    with its own ``C_k``, and pass 2's messages are formed from pass 1's ``h``."""
    from sarnet_jax.models import make

    extra = {"gate": "learned", "gate_mode": "sample"} if name == "ic3net" else {}
    model = make(name, encoder_units=6, lstm_units=7, rounds=2, **extra)
    rng = np.random.default_rng(4)
    params = jax.tree.map(
        lambda x: jnp.asarray(np.asarray(x) + 0.3 * rng.normal(size=x.shape), jnp.float32),
        model.init(jax.random.key(0), OBS, ACT, N),
    )
    assert {"message_proj", "message_proj_1"} <= set(params)
    p64 = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    zero = model.initial_carry((), N)
    h, c = (0.5 * rng.normal(size=zero.h.shape) for _ in range(2))
    gate = rng.integers(0, 2, N).astype(np.float64) if name == "ic3net" else np.ones(N)
    carry = zero.replace(h=jnp.asarray(h, jnp.float32), c=jnp.asarray(c, jnp.float32))
    if name == "ic3net":
        carry = carry.replace(gate=jnp.asarray(gate, jnp.float32))
    obs, alive = rng.normal(size=(N, OBS)), np.array([1, 1, 0, 1], bool)
    ref = numpy_message_lstm_step(p64, "commnet", h, c, obs, alive, gate, rounds=2)
    carry, out = jax.jit(model.apply, static_argnums=5)(
        params, carry, jnp.asarray(obs, jnp.float32), alive, None, False
    )
    for key in ("h", "c"):
        np.testing.assert_allclose(getattr(carry, key), ref[key], atol=1e-5, rtol=1e-5, err_msg=key)
    np.testing.assert_allclose(out.logits, ref["logits"], atol=1e-5, rtol=1e-5)
    # one pass of the same parameters differs: the second pass is not a no-op
    one = numpy_message_lstm_step(p64, "commnet", h, c, obs, alive, gate, rounds=1)
    assert not np.allclose(one["h"], ref["h"], atol=1e-3)


@pytest.mark.parametrize("pool", ["mean", "sum", "max"])
def test_commnet_message_pools_match_numpy(pool):
    """Every pool against the loop reference, with dead agents, closed gates, a
    receiver with no live sender, and negative states (max must not floor at 0)."""
    from sarnet_jax.models.commnet import commnet_message

    rng = np.random.default_rng(7)
    h = rng.normal(size=(3, 5, 4)) - 0.5
    alive = np.array([[1, 0, 1, 1, 1], [1, 1, 1, 1, 1], [0, 0, 1, 0, 0]], bool)
    gate = np.array([[1, 1, 0, 1, 1], [1, 1, 1, 1, 1], [1, 1, 1, 1, 1]], np.float64)
    got = commnet_message(jnp.asarray(h, jnp.float32), jnp.asarray(alive), jnp.asarray(gate, jnp.float32), pool)
    ref = np.stack([_commnet_message(h[b], alive[b], gate[b], pool) for b in range(3)])
    np.testing.assert_allclose(np.asarray(got), ref, atol=1e-6)
    assert np.all(np.asarray(got)[2] == 0.0)  # the lone car hears nothing in any pool
    if pool == "max":
        assert (ref[1] < 0).any()
    # the gradient reaches the senders' states and stays finite
    grad = jax.grad(lambda x: commnet_message(x, jnp.asarray(alive), None, pool).sum())(jnp.asarray(h, jnp.float32))
    assert np.isfinite(np.asarray(grad)).all() and np.abs(np.asarray(grad)[1]).sum() > 0


@pytest.mark.parametrize("name,pool", [("commnet", "sum"), ("commnet", "max"), ("ic3net", "max")])
def test_commnet_pool_model_matches_numpy(name, pool):
    """The pool option through a whole model step (IC3Net with sampled gates)."""
    from sarnet_jax.models import make

    extra = {"gate": "learned", "gate_mode": "sample"} if name == "ic3net" else {}
    model = make(name, encoder_units=6, lstm_units=7, pool=pool, **extra)
    rng = np.random.default_rng(5)
    params = jax.tree.map(
        lambda x: jnp.asarray(np.asarray(x) + 0.3 * rng.normal(size=x.shape), jnp.float32),
        model.init(jax.random.key(0), OBS, ACT, N),
    )
    p64 = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    zero = model.initial_carry((), N)
    h, c = (0.5 * rng.normal(size=zero.h.shape) for _ in range(2))
    gate = np.array([1.0, 0.0, 1.0, 1.0]) if name == "ic3net" else np.ones(N)
    carry = zero.replace(h=jnp.asarray(h, jnp.float32), c=jnp.asarray(c, jnp.float32))
    if name == "ic3net":
        carry = carry.replace(gate=jnp.asarray(gate, jnp.float32))
    obs, alive = rng.normal(size=(N, OBS)), np.array([1, 1, 0, 1], bool)
    ref = numpy_message_lstm_step(p64, "commnet", h, c, obs, alive, gate, rounds=1, pool=pool)
    carry, out = model.apply(params, carry, jnp.asarray(obs, jnp.float32), alive, None, False)
    np.testing.assert_allclose(carry.h, ref["h"], atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(out.logits, ref["logits"], atol=1e-5, rtol=1e-5)
    mean = numpy_message_lstm_step(p64, "commnet", h, c, obs, alive, gate, rounds=1)
    assert not np.allclose(mean["h"], ref["h"], atol=1e-4)  # the pool is not a no-op


def test_commnet_pool_rejects_unknown():
    from sarnet_jax.models import make

    with pytest.raises(ValueError, match="pool"):
        make("commnet", pool="median")


def test_ic3net_always_equals_commnet(harness):
    always, commnet = harness("ic3net:always"), harness("commnet")
    obs = jnp.asarray(np.random.default_rng(0).normal(size=(2, N, OBS)), jnp.float32)
    alive = jnp.array([[1, 1, 0, 1], [1, 1, 1, 1]], bool)
    carry = commnet.random_carry((2,), 1)
    _, a = always.step(
        always.params, always.model.initial_carry((2,), N).replace(h=carry.h, c=carry.c), obs, alive, None, train=False
    )
    _, b = commnet.step(commnet.params, carry, obs, alive, None, train=False)
    np.testing.assert_allclose(a.logits, b.logits, atol=1e-6)
    np.testing.assert_allclose(a.value, b.value, atol=1e-6)


def test_ic3net_closed_gate_neither_sends_nor_receives(harness):
    hz = harness("ic3net:gumbel")
    carry = hz.random_carry((2,), 2)
    carry = carry.replace(gate=jnp.array([[1, 0, 1, 1], [1, 1, 1, 0]], jnp.float32))
    obs = jnp.asarray(np.random.default_rng(3).normal(size=(2, N, OBS)), jnp.float32)
    alive = jnp.ones((2, N), bool)
    silent = np.array([1, 3])  # per batch element
    # changing a silent agent's hidden state changes nobody else's output
    h_b = carry.h.at[np.arange(2), silent].add(5.0)
    _, out_a = hz.step(hz.params, carry, obs, alive, None, train=False)
    _, out_b = hz.step(hz.params, carry.replace(h=h_b), obs, alive, None, train=False)
    for b in range(2):
        others = [i for i in range(N) if i != silent[b]]
        np.testing.assert_allclose(out_b.logits[b, others], out_a.logits[b, others], atol=1e-6)
    # a silent agent receives nothing: everyone else's state is irrelevant to it
    h_c = jnp.where(jnp.arange(N)[None, :, None] == silent[:, None, None], carry.h, carry.h + 5.0)
    _, out_c = hz.step(hz.params, carry.replace(h=h_c), obs, alive, None, train=False)
    for b in range(2):
        np.testing.assert_allclose(out_c.logits[b, silent[b]], out_a.logits[b, silent[b]], atol=1e-6)


def test_ic3net_sampled_gate_distribution_and_replay(harness):
    hz = harness("ic3net:sample")
    batch = 4000
    rng = np.random.default_rng(4)
    obs = jnp.asarray(np.broadcast_to(rng.normal(size=(N, OBS)), (batch, N, OBS)), jnp.float32)
    alive = jnp.ones((batch, N), bool)
    carry = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)), hz.random_carry((), 5))
    _, out = hz.step(hz.params, carry, obs, alive, jax.random.key(6), train=True)
    gate = np.asarray(out.gate)
    assert set(np.unique(gate)) <= {0.0, 1.0}
    log_probs = np.asarray(jax.nn.log_softmax(out.gate_logits[0]))
    # frequencies follow the gate head's softmax (4000 draws: 4 standard errors <= 0.032)
    np.testing.assert_allclose(gate.mean(axis=0), np.exp(log_probs[:, 1]), atol=0.032)
    np.testing.assert_allclose(out.gate_log_prob, np.where(gate == 1, log_probs[:, 1], log_probs[:, 0]), atol=1e-5)
    # replaying recorded decisions returns their log-probabilities and carries them as the next gate
    flipped = 1 - gate[:2]
    replay = jax.jit(lambda p, c, o, a, g: hz.model.apply(p, c, o, a, jax.random.key(0), True, gate_action=g))
    carry2, out2 = replay(hz.params, jax.tree.map(lambda x: x[:2], carry), obs[:2], alive[:2], flipped)
    np.testing.assert_array_equal(out2.gate, flipped)
    np.testing.assert_array_equal(carry2.gate, flipped)
    np.testing.assert_allclose(out2.gate_log_prob, np.where(flipped == 1, log_probs[:, 1], log_probs[:, 0]), atol=1e-5)


def _two_step_loss(model, params, carry, obs, alive, key):
    keys = jax.random.split(key)
    carry, _ = model.apply(params, carry, obs[0], alive, keys[0], True)
    _, out = model.apply(params, carry, obs[1], alive, keys[1], True)
    return jnp.sum(out.logits**2)


def test_ic3net_gumbel_gate_is_hard_and_differentiable(harness):
    hz = harness("ic3net:gumbel")
    carry = hz.random_carry((2,), 7)
    obs = jnp.asarray(np.random.default_rng(8).normal(size=(2, 2, N, OBS)), jnp.float32)
    alive = jnp.ones((2, N), bool)
    _, out = hz.step(hz.params, carry, obs[0], alive, jax.random.key(9), train=True)
    assert set(np.unique(np.asarray(out.gate))) <= {0.0, 1.0}
    # the step-1 gate decides step-2 messages; its straight-through gradient reaches the gate head
    grads = jax.jit(jax.grad(lambda p: _two_step_loss(hz.model, p, carry, obs, alive, jax.random.key(10))))(hz.params)
    assert np.abs(np.asarray(grads["gate"]["kernel"])).max() > 0
