"""SARNet against a plain numpy implementation of its equations.

The reference below is written from ``sarnet_original.md`` §2.2 (equations of
the thought, question, memory and action units), agent by agent with explicit
loops over receivers and senders, in float64. It shares nothing with the Flax
code except the parameter pytree (whose leaves are perturbed so that every
bias is non-zero).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.models import make
from sarnet_jax.models.sarnet import SARNetCarry, SARNetCell

N, OBS, ACT = 4, 5, 3


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _linear(p, x):
    return x @ p["kernel"] + p["bias"]


def numpy_sarnet_step(
    p, h_prev, c_prev, m_prev, obs, alive, attention_mode, feed_interactions, use_memory, memory_clip=None
):
    """One SARNet step for one team, ``obs: [N, obs]``; returns a dict of every quantity."""
    n = obs.shape[0]
    d_q = p["thought"]["query"]["kernel"].shape[1]
    units = h_prev.shape[1]
    # (1) thought unit: pre-encoder + TF LSTM (gates i, j, f, o; forget bias 1)
    x = np.maximum(_linear(p["core"]["encoder"]["dense"], obs), 0.0)
    h, c = np.zeros_like(h_prev), np.zeros_like(c_prev)
    for i in range(n):
        z = _linear(p["core"]["lstm"]["gates"], np.concatenate([x[i], h_prev[i]]))
        gi, gj, gf, go = (z[k * units : (k + 1) * units] for k in range(4))
        c[i] = _sigmoid(gf + 1.0) * c_prev[i] + _sigmoid(gi) * np.tanh(gj)
        h[i] = _sigmoid(go) * np.tanh(c[i])
    q = _linear(p["thought"]["query"], h)
    k = _linear(p["thought"]["key"], h)
    v = _linear(p["thought"]["value"], h)
    # (2) question unit: s_ij = w·(q_i ⊙ k_j) + b, softmax_j(s / sqrt(d_q)) over live j (self included)
    alpha = np.zeros((n, n))
    for i in range(n):
        if not alive[i]:
            continue
        senders = [j for j in range(n) if alive[j]]
        s = np.array(
            [
                (p["question"]["w"] @ (q[i] * k[j]) + p["question"]["b"]) if attention_mode == "lin" else q[i] @ k[j]
                for j in senders
            ]
        ) / np.sqrt(d_q)
        e = np.exp(s - s.max())
        alpha[i, senders] = e / e.sum()
    # (3) memory unit: u_ij = W_r(m ⊙ v_j + v_j) + b_r (or W_r(m ⊙ v_j) + b_r + v_j); r_i = Σ α_ij u_ij; m = W_m r + b_m
    mem = m_prev if use_memory else np.zeros_like(m_prev)
    w_r, b_r = p["memory"]["interact_kernel"], p["memory"]["interact_bias"]
    r = np.zeros_like(m_prev)
    for i in range(n):
        for j in range(n):
            if feed_interactions:
                u_ij = (mem[i] * v[j] + v[j]) @ w_r + b_r
            else:
                u_ij = (mem[i] * v[j]) @ w_r + b_r + v[j]
            r[i] += alpha[i, j] * u_ij
    m = _linear(p["memory"]["final"], r)
    if memory_clip is not None:  # the optional bound (SARNetConfig.memory_clip; the original has none)
        m = np.clip(m, -memory_clip, memory_clip)
    # (4) action unit on [h; m]
    zact = np.maximum(_linear(p["action"]["hidden"], np.concatenate([h, m], axis=1)), 0.0)
    logits = _linear(p["logits"], zact)
    value = _linear(p["value"], zact)[:, 0]
    return dict(h=h, c=c, q=q, k=k, v=v, attention=alpha, memory=m, logits=logits, value=value)


def _variant(harness, **changes):
    """The harness's SARNet with some config fields changed, and matching parameters."""
    hz = harness("sarnet")
    config = dataclasses.replace(hz.model.config, **changes)
    params = hz.params
    if config.attention == "dot":  # the plain dot product has no parameters
        params = {k: v for k, v in params.items() if k != "question"}
    return config, params


@pytest.mark.parametrize(
    "attention,feed_interactions,memory,memory_clip",
    [
        ("lin", True, True, None),
        ("dot", True, True, None),
        ("lin", False, True, None),
        ("lin", True, False, None),
        ("lin", True, True, 0.05),
    ],
)
def test_sarnet_matches_numpy_equations(harness, attention, feed_interactions, memory, memory_clip):
    config, params = _variant(
        harness, attention=attention, feed_interactions=feed_interactions, memory=memory, memory_clip=memory_clip
    )
    cell = SARNetCell(config, ACT)

    @jax.jit
    def step(carry, obs, alive):
        (carry, out), state = cell.apply(
            {"params": params},
            carry,
            obs,
            alive,
            False,
            None,
            capture_intermediates=True,
            mutable=["intermediates"],
        )
        q, k, v = state["intermediates"]["thought"]["__call__"][0]
        return carry, out, (q, k, v)

    rng = np.random.default_rng(0)
    p64 = jax.tree.map(lambda x: np.asarray(x, np.float64), params)
    alive_steps = [np.array([1, 1, 0, 1], bool), np.array([1, 1, 1, 1], bool), np.array([0, 1, 1, 0], bool)]
    carry = SARNetCarry(
        h=jnp.asarray(rng.normal(size=(N, config.lstm_units)), jnp.float32) * 0.5,
        c=jnp.asarray(rng.normal(size=(N, config.lstm_units)), jnp.float32) * 0.5,
        memory=jnp.asarray(rng.normal(size=(N, config.value_units)), jnp.float32) * 0.5,
    )
    h, c, m = (np.asarray(x, np.float64) for x in (carry.h, carry.c, carry.memory))
    # three steps: the memory and LSTM state must follow the recurrence, with agents dying and reviving
    for alive in alive_steps:
        obs = rng.normal(size=(N, OBS))
        ref = numpy_sarnet_step(p64, h, c, m, obs, alive, attention, feed_interactions, memory, memory_clip)
        if memory_clip is not None:  # the bound binds on this input
            assert np.max(np.abs(ref["memory"])) == pytest.approx(memory_clip)
        carry, out, (q, k, v) = step(carry, jnp.asarray(obs, jnp.float32), jnp.asarray(alive))
        got = dict(
            h=carry.h,
            c=carry.c,
            q=q,
            k=k,
            v=v,
            attention=out.attention,
            memory=out.memory,
            logits=out.logits,
            value=out.value,
        )
        for name, value in got.items():
            np.testing.assert_allclose(np.asarray(value), ref[name], atol=1e-5, rtol=1e-5, err_msg=name)
        np.testing.assert_array_equal(np.asarray(carry.memory), np.asarray(out.memory))
        h, c, m = ref["h"], ref["c"], ref["memory"]


@pytest.mark.parametrize("bad", [0.0, -1.0, True, "1"])
def test_sarnet_memory_clip_is_validated(bad):
    from sarnet_jax.models.sarnet import SARNetConfig

    with pytest.raises(ValueError, match="memory_clip"):
        SARNetConfig(memory_clip=bad)


def test_sarnet_dropout_only_in_training(harness):
    """Dropout masks depend on the key with ``train=True`` and are off with ``train=False``."""
    hz = harness("sarnet")
    carry = hz.random_carry((2,), 0)
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(2, N, OBS)), jnp.float32)
    alive = jnp.ones((2, N), bool)
    memory = lambda key, train: hz.step(hz.params, carry, obs, alive, key, train=train)[1].memory  # noqa: E731
    eval_a, eval_b = memory(jax.random.key(0), False), memory(jax.random.key(1), False)
    train_a, train_a2, train_b = (
        memory(jax.random.key(0), True),
        memory(jax.random.key(0), True),
        memory(jax.random.key(1), True),
    )
    np.testing.assert_array_equal(eval_a, eval_b)
    np.testing.assert_array_equal(train_a, train_a2)
    assert not np.allclose(train_a, train_b)
    assert not np.allclose(train_a, eval_a)
    # keep = 1 switches dropout off entirely: training equals evaluation, and needs no key
    config, _ = _variant(harness, memory_keep=1.0, read_keep=1.0)
    no_drop = make("sarnet", **dataclasses.asdict(config))
    no_drop_step = jax.jit(lambda p, c, o, a: no_drop.apply(p, c, o, a, None, True)[1].memory)
    np.testing.assert_allclose(no_drop_step(hz.params, carry, obs, alive), eval_a, atol=1e-6)
