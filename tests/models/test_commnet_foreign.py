"""CommNet's ``foreign_senders``: the original SARNet code's cross-team message
(``sarnet_original.md`` §3, bug 4), against plain numpy, and the interface
that carries the other teams' hidden states (``apply(..., foreign=...)``,
``models.foreign_states``)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax import models
from sarnet_jax.models.commnet import commnet_message

W = dict(encoder_units=6, lstm_units=7)


def _numpy_message(h, alive, foreign, pool):
    """c_i = (Σ_{j≠i alive} h_j + Σ_k f_k) / max(n_i, 1) for a live receiver i, else 0."""
    n = h.shape[0]
    out = np.zeros_like(h)
    for i in range(n):
        if not alive[i]:
            continue
        senders = [j for j in range(n) if j != i and alive[j]]
        total = sum((h[j] for j in senders), np.zeros(h.shape[-1])) + foreign.sum(0)
        out[i] = total / max(len(senders), 1) if pool == "mean" else total
    return out


@pytest.mark.parametrize("pool", ["mean", "sum"])
def test_cross_team_message_matches_numpy(pool):
    rng = np.random.default_rng(0)
    h = rng.normal(size=(3, 4, 5)).astype(np.float32)  # [B, n, H]
    foreign = rng.normal(size=(3, 6, 5)).astype(np.float32)  # [B, M, H]
    alive = np.array([[True] * 4, [True, False, True, True], [False, False, False, True]])
    got = commnet_message(jnp.asarray(h), jnp.asarray(alive), None, pool, jnp.asarray(foreign))
    ref = np.stack([_numpy_message(h[b], alive[b], foreign[b], pool) for b in range(3)])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)
    # the predator-prey case that makes the leak large: two prey divide by 1
    two = commnet_message(jnp.asarray(h[:, :2]), jnp.ones((3, 2), bool), None, "mean", jnp.asarray(foreign))
    np.testing.assert_allclose(two[:, 0], h[:, 1] + foreign.sum(1), rtol=1e-5, atol=1e-5)


def test_zero_foreign_states_give_the_plain_commnet():
    """With every foreign state 0 the cross-team CommNet is CommNet itself
    (same parameters, same outputs): the flag adds a term, nothing else."""
    plain, leak = models.make("commnet", **W), models.make("commnet", **W, foreign_senders=True)
    assert plain.foreign_width is None and leak.foreign_width == 7
    params = plain.init(jax.random.key(0), 5, 3, 4)
    assert jax.tree.structure(params) == jax.tree.structure(leak.init(jax.random.key(0), 5, 3, 4))
    obs = jax.random.normal(jax.random.key(1), (2, 4, 5))
    carry = plain.initial_carry((2,), 4).replace(h=jax.random.normal(jax.random.key(2), (2, 4, 7)))
    alive = jnp.ones((2, 4), bool)
    c0, out0 = plain.apply(params, carry, obs, alive, None, False)
    c1, out1 = leak.apply(params, carry, obs, alive, None, False, foreign=jnp.zeros((2, 3, 7)))
    np.testing.assert_allclose(out1.logits, out0.logits, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(c1.h, c0.h, rtol=1e-6, atol=1e-6)
    _, out2 = leak.apply(params, carry, obs, alive, None, False, foreign=jnp.ones((2, 3, 7)))
    assert float(jnp.abs(out2.logits - out0.logits).max()) > 1e-3  # the foreign term is read


def test_foreign_is_required_checked_and_rejected_elsewhere():
    leak = models.make("commnet", **W, foreign_senders=True)
    params = leak.init(jax.random.key(0), 5, 3, 4)
    carry, obs, alive = leak.initial_carry((2,), 4), jnp.zeros((2, 4, 5)), jnp.ones((2, 4), bool)
    with pytest.raises(ValueError, match="reads the other teams' hidden states"):
        leak.apply(params, carry, obs, alive, None, False)
    with pytest.raises(ValueError, match=r"foreign must have shape obs.shape\[:-2\] \+ \(M, 7\)"):
        leak.apply(params, carry, obs, alive, None, False, foreign=jnp.zeros((2, 3, 6)))
    with pytest.raises(ValueError, match=r"foreign must have shape"):
        leak.apply(params, carry, obs, alive, None, False, foreign=jnp.zeros((3, 3, 7)))
    plain = models.make("tarmac", **W, key_units=4, value_units=5)
    p2 = plain.init(jax.random.key(0), 5, 3, 4)
    with pytest.raises(ValueError, match="foreign is only meaningful"):
        plain.apply(p2, plain.initial_carry((2,), 4), obs, alive, None, False, foreign=jnp.zeros((2, 3, 7)))
    with pytest.raises(ValueError, match="foreign_senders=True sums the other teams' states"):
        models.make("commnet", **W, foreign_senders=True, pool="max")
    with pytest.raises(ValueError, match="foreign_senders must be a bool"):
        models.make("commnet", **W, foreign_senders=1)


def test_foreign_states_concatenate_the_other_teams_and_stop_gradients():
    sar = models.make("sarnet", **W, query_units=4, value_units=5, action_units=8)
    leak = models.make("commnet", **W, foreign_senders=True)
    team_models = {"predator": sar, "prey": leak, "third": models.make("rmaddpg", **W)}
    carry = {
        "predator": sar.initial_carry((2,), 3).replace(h=jnp.full((2, 3, 7), 1.0)),
        "prey": leak.initial_carry((2,), 2).replace(h=jnp.full((2, 2, 7), 5.0)),
        "third": team_models["third"].initial_carry((2,), 1).replace(h=jnp.full((2, 1, 7), 2.0)),
    }
    assert models.foreign_states(team_models, carry, "predator") is None  # SARNet reads no other team
    got = models.foreign_states(team_models, carry, "prey")
    assert got.shape == (2, 4, 7)
    np.testing.assert_array_equal(got[:, :3], 1.0)  # team order, the reader's own team left out
    np.testing.assert_array_equal(got[:, 3:], 2.0)
    grad = jax.grad(
        lambda h: models.foreign_states(
            team_models, {**carry, "predator": carry["predator"].replace(h=h)}, "prey"
        ).sum()
    )
    np.testing.assert_array_equal(grad(carry["predator"].h), 0.0)
    with pytest.raises(ValueError, match="there are none"):
        models.foreign_states({"prey": leak}, {"prey": carry["prey"]}, "prey")
