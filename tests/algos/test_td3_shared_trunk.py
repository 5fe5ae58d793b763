"""The shared-trunk critic (``TD3Config.critic_arch="shared_trunk"``): its
equations against a plain numpy GRU, its gradients against the per-agent
critics it equals when every agent's critic is the trunk plus its own head,
and the replay's and optimiser's layout, on the two-team probe (team
``red``: 2 agents, ``blue``: 1). The shared batch against per-agent batches
drawing the same indices is in ``test_td3_actor_update`` (for both critic
layouts), the learning run on the probe in ``test_td3``."""

from __future__ import annotations

import _td3_probe
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.algos.td3 import TD3Config, make_trainer
from sarnet_jax.algos.td3 import critic as td3_critic
from sarnet_jax.algos.td3 import update as td3_update
from sarnet_jax.training import ConfigError

_td3_probe.register()

TINY = _td3_probe.TINY


def _config(**changes) -> TD3Config:
    return _td3_probe.probe_config("commnet", "rmaddpg", **{"critic_arch": "shared_trunk", **changes})


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _numpy_gru(p, h, x):
    """The trunk's GRU over ``x: [T, B, D]`` from ``h: [B, U]`` in plain numpy
    (TF1's GRUCell on a ReLU input layer): states ``[T, B, U]``."""
    p = {k: np.asarray(v, np.float64) for k, v in p.items()}
    units = h.shape[-1]
    out = []
    for x_t in np.asarray(x, np.float64):
        e = np.maximum(x_t @ p["w_in"] + p["b_in"], 0.0)
        g = _sigmoid(np.concatenate([e, h], -1) @ np.concatenate([p["w_gx"], p["w_gh"]]) + p["b_g"])
        r, u = g[:, :units], g[:, units:]
        c = np.tanh(np.concatenate([e, r * h], -1) @ np.concatenate([p["w_cx"], p["w_ch"]]) + p["b_c"])
        h = u * h + (1.0 - u) * c
        out.append(h)
    return np.stack(out)


@pytest.mark.parametrize("batches", [1, 3])
def test_trunk_q_values_match_numpy(batches):
    """``Q_pk = w_pk · GRU_k(x) + b_pk`` on one shared batch (every head on it)
    and on per-agent batches (head p on batch p); the acting step advances the
    one trunk state."""
    n, units, dim, steps, b = 3, 5, 7, 4, 2
    params = td3_critic.critic_init(jax.random.key(0), dim, units, n, "shared_trunk")
    assert td3_critic.is_shared_trunk(params)
    assert params["heads"]["w_out"].shape == (n, 2, units) and params["trunk"]["w_in"].shape == (2, dim, units)
    x = jax.random.normal(jax.random.key(1), (steps, batches, b, dim))
    h0 = 0.3 * jax.random.normal(jax.random.key(2), (batches, b, 2, units))
    q = np.asarray(td3_critic.twin_q_all(params, h0, x))
    assert q.shape == (n, 2, steps, b)
    for p in range(n):
        for k in range(2):
            one = jax.tree.map(lambda v: v[k], params["trunk"])
            hs = _numpy_gru(one, np.asarray(h0[min(p, batches - 1), :, k], np.float64), x[:, min(p, batches - 1)])
            ref = hs @ np.asarray(params["heads"]["w_out"][p, k]) + float(params["heads"]["b_out"][p, k])
            np.testing.assert_allclose(q[p, k], ref, rtol=1e-4, atol=1e-5)
    # acting: one step of the trunk state [E, 1, 2, U]
    h_act = h0[:, :, None][0]  # [B, 1, 2, U] with E = B
    stepped = np.asarray(td3_critic.critic_step_all(params, h_act, x[0, 0]))
    for k in range(2):
        one = jax.tree.map(lambda v: v[k], params["trunk"])
        ref = _numpy_gru(one, np.asarray(h_act[:, 0, k], np.float64), x[:1, 0])[0]
        np.testing.assert_allclose(stepped[:, 0, k], ref, rtol=1e-4, atol=1e-5)


def _as_per_agent(params, n):
    """The per-agent critics equal to a shared trunk: agent p's twin k is
    trunk k with head (p, k); leaves ``[N, 2, ...]``."""
    trunk = jax.tree.map(lambda v: jnp.broadcast_to(v, (n,) + v.shape), params["trunk"])
    return {**trunk, **params["heads"]}


def test_trunk_gradients_are_the_per_agent_critics_summed():
    """Each head gets its own agent's loss gradient and the trunk the sum of
    the agents' gradients: the per-agent critics' gradients at the equal
    parameters, heads as they are, trunk leaves summed over agents."""
    n, units, dim, steps, b = 3, 6, 5, 3, 4
    params = td3_critic.critic_init(jax.random.key(3), dim, units, n, "shared_trunk")
    x = jax.random.normal(jax.random.key(4), (steps, 1, b, dim))
    h0 = 0.2 * jax.random.normal(jax.random.key(5), (1, b, 2, units))
    y = jax.random.normal(jax.random.key(6), (n, steps, b))
    valid = jnp.ones((n, steps, b)).at[1, -1].set(0.0)
    weights = jnp.ones((n, b))
    (_, (loss, q, _)), grads = jax.value_and_grad(td3_update._trunk_critic_loss, has_aux=True)(
        params, h0, x, y, valid, weights, 1e-3
    )
    per_agent = _as_per_agent(params, n)
    x_own = jnp.broadcast_to(x[:, 0][None], (n,) + x[:, 0].shape)
    h_own = jnp.broadcast_to(h0, (n,) + h0.shape[1:])
    grad_fn = jax.vmap(jax.value_and_grad(td3_update._agent_critic_loss, has_aux=True), in_axes=(0,) * 6 + (None,))
    (loss_ref, (q_ref, _)), grads_ref = grad_fn(per_agent, h_own, x_own, y, valid, weights, 1e-3)
    np.testing.assert_allclose(np.asarray(loss), np.asarray(loss_ref), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(q), np.asarray(q_ref), rtol=1e-5, atol=1e-6)
    for name, g in grads["heads"].items():
        np.testing.assert_allclose(np.asarray(g), np.asarray(grads_ref[name]), rtol=1e-4, atol=1e-7, err_msg=name)
    for name, g in grads["trunk"].items():
        summed = np.asarray(grads_ref[name]).sum(axis=0)
        np.testing.assert_allclose(np.asarray(g), summed, rtol=1e-4, atol=1e-6, err_msg=name)


@pytest.fixture(scope="module")
def warm():
    trainer = make_trainer(_config())
    runner = jax.jit(lambda k: trainer.warmup(trainer.init(k)))(jax.random.key(0))
    return trainer.context, runner


def test_replay_and_optimiser_hold_one_trunk_state(warm):
    ctx, runner = warm
    assert ctx.critic_groups == 1
    assert runner.buffer.data.critic_carry.shape[-3:] == (1, 2, 8)
    assert runner.rollout.policy_carry.critic.shape == (4, 1, 2, 8)
    opt = runner.train.critic_opt
    assert set(opt) == {"trunk", "heads"}
    # the per-variable clip and Adam see each trunk twin (leading 2) and each head (leading [N, 2])
    assert {x.shape[:1] for x in jax.tree.leaves(opt["trunk"]) if x.ndim} == {(2,)}
    assert {x.shape[:2] for x in jax.tree.leaves(opt["heads"]) if x.ndim >= 2} == {(3, 2)}


def test_unknown_critic_arch_is_rejected_naming_the_field():
    with pytest.raises(ConfigError, match="TD3Config.critic_arch must be one of"):
        _config(critic_arch="shared").validate()
