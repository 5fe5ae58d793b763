"""Contract tests run on every registered communication architecture.

Tests taking ``model_key`` run once per entry of ``conftest.CONFIGS``; each
model's parameters and jitted steps come from the session-wide ``harness``
so the suite stays fast on CPU.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.models import ModelOutput, make, registered
from sarnet_jax.validation import ConfigError

N, OBS, ACT = 4, 5, 3


def test_every_registered_model_is_covered(model_configs):
    assert {name for name, _ in model_configs.values()} | {"none"} == set(registered())
    # the alias builds the same architecture
    alias, full = make("none"), make("rmaddpg")
    assert alias.config == full.config
    shapes = lambda m: jax.eval_shape(lambda k: m.init(k, OBS, ACT, N), jax.random.key(0))  # noqa: E731
    assert shapes(alias) == shapes(full)


def _inputs(batch_shape, seed, dead=()):
    rng = np.random.default_rng(seed)
    obs = jnp.asarray(rng.normal(size=(*batch_shape, N, OBS)), jnp.float32)
    alive = np.ones((*batch_shape, N), bool)
    for agent in dead:
        alive[..., agent] = False
    return obs, jnp.asarray(alive)


def _outputs(out: ModelOutput) -> dict[str, jax.Array]:
    return {k: v for k, v in vars(out).items() if v is not None}


def _check_output_shapes(out: ModelOutput, batch: tuple[int, ...]) -> None:
    assert out.logits.shape == (*batch, N, ACT) and out.logits.dtype == jnp.float32
    assert out.value.shape == (*batch, N) and out.value.dtype == jnp.float32
    if out.attention is not None:
        assert out.attention.shape == (*batch, N, N)
    if out.memory is not None:
        assert out.memory.shape[:-1] == (*batch, N)
    for name in ("gate", "gate_log_prob"):
        if getattr(out, name) is not None:
            assert getattr(out, name).shape == (*batch, N)
    if out.gate_logits is not None:
        assert out.gate_logits.shape == (*batch, N, 2)


def test_shapes_dtypes_jit_and_vmap(model_key, harness):
    hz = harness(model_key)
    batch = (2, 3)
    obs, alive = _inputs(batch, 0, dead=(1,))
    carry0 = hz.model.initial_carry(batch, N)
    carry, out = hz.step(hz.params, carry0, obs, alive, None, train=False)
    assert jax.tree.structure(carry) == jax.tree.structure(carry0)
    for new, old in zip(jax.tree.leaves(carry), jax.tree.leaves(carry0)):
        assert new.shape == old.shape and new.dtype == old.dtype == jnp.float32
        assert new.shape[: len(batch) + 1] == (*batch, N)
    _check_output_shapes(out, batch)
    # vmap over the leading batch axis agrees with the batched call (unbatched
    # ``[N, obs]`` inputs are exercised by the gradient test)
    eval_step = functools.partial(hz.model.apply, key=None, train=False)
    _, mapped = jax.jit(jax.vmap(eval_step, in_axes=(None, 0, 0, 0)))(hz.params, carry0, obs, alive)
    for name, value in _outputs(out).items():
        np.testing.assert_allclose(_outputs(mapped)[name], value, atol=1e-5, err_msg=name)


def test_second_call_does_not_recompile(model_key, harness):
    hz = harness(model_key)
    carry = hz.model.initial_carry((2,), N)
    obs, alive = _inputs((2,), 0)
    carry, _ = hz.step(hz.params, carry, obs, alive, jax.random.key(0), train=False)
    traces = hz.traces
    for seed in range(1, 4):
        obs, alive = _inputs((2,), seed, dead=(seed % N,))
        carry, _ = hz.step(hz.params, carry, obs, alive, jax.random.key(seed), train=False)
    assert hz.traces == traces


def test_eval_is_deterministic(model_key, harness):
    hz = harness(model_key)
    obs, alive = _inputs((2,), 1, dead=(2,))
    carry = hz.random_carry((2,), 0)
    a = hz.step(hz.params, carry, obs, alive, jax.random.key(0), train=False)
    b = hz.step(hz.params, carry, obs, alive, jax.random.key(1), train=False)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    # train=True is a pure function of the key, with the same output structure
    c = hz.step(hz.params, carry, obs, alive, jax.random.key(7), train=True)
    d = hz.step(hz.params, carry, obs, alive, jax.random.key(7), train=True)
    assert jax.tree.structure(c) == jax.tree.structure(a)
    _check_output_shapes(c[1], (2,))
    for x, y in zip(jax.tree.leaves(c), jax.tree.leaves(d)):
        np.testing.assert_array_equal(x, y)


def _two_steps(hz, carry, obs_pair, alive_pair):
    outs = []
    for obs, alive in zip(obs_pair, alive_pair):
        carry, out = hz.step(hz.params, carry, obs, alive, None, train=False)
        outs.append(out)
    return carry, outs


def test_permutation_equivariance(model_key, harness):
    hz = harness(model_key)
    perm = np.array([2, 0, 3, 1])
    carry = hz.random_carry((2,), 3)
    obs1, alive1 = _inputs((2,), 4, dead=(3,))
    obs2, alive2 = _inputs((2,), 5, dead=(0,))
    carry_a, outs_a = _two_steps(hz, carry, (obs1, obs2), (alive1, alive2))
    permute = lambda x: x[:, perm]  # noqa: E731  (agent axis is axis 1 here)
    carry_b, outs_b = _two_steps(
        hz, jax.tree.map(permute, carry), (permute(obs1), permute(obs2)), (permute(alive1), permute(alive2))
    )
    for out_a, out_b in zip(outs_a, outs_b):
        for name, value in _outputs(out_a).items():
            expected = value[:, perm][:, :, perm] if name == "attention" else value[:, perm]
            np.testing.assert_allclose(_outputs(out_b)[name], expected, atol=1e-5, err_msg=name)
    for x, y in zip(jax.tree.leaves(carry_a), jax.tree.leaves(carry_b)):
        np.testing.assert_allclose(y, x[:, perm], atol=1e-5)


def test_dead_agent_is_isolated(model_key, harness):
    """Nothing about a dead agent (its observation or its recurrent state) reaches anyone else."""
    hz = harness(model_key)
    dead = 2
    others = np.array([i for i in range(N) if i != dead])
    obs, alive = _inputs((2,), 6, dead=(dead,))
    carry = hz.random_carry((2,), 7)
    rng = np.random.default_rng(8)
    obs_b = obs.at[:, dead].set(jnp.asarray(rng.normal(size=(2, OBS)) * 3.0, jnp.float32))
    carry_b = jax.tree.map(
        lambda x: x.at[:, dead].set(jnp.asarray(rng.normal(size=x[:, dead].shape) * 3.0, jnp.float32)), carry
    )
    _, out_a = hz.step(hz.params, carry, obs, alive, None, train=False)
    _, out_b = hz.step(hz.params, carry_b, obs_b, alive, None, train=False)
    for name, value in _outputs(out_a).items():
        got = _outputs(out_b)[name]
        if name == "attention":
            np.testing.assert_allclose(got[:, others][:, :, others], value[:, others][:, :, others], atol=1e-6)
            assert np.all(np.asarray(value[:, :, dead]) == 0) and np.all(np.asarray(value[:, dead]) == 0)
        else:
            np.testing.assert_allclose(got[:, others], value[:, others], atol=1e-6, err_msg=name)


def _logit_of_agent0_after_two_steps(model, params, obs_first, obs_second, alive):
    carry = model.initial_carry((), N)
    carry, _ = model.apply(params, carry, obs_first, alive, None, False)
    _, out = model.apply(params, carry, obs_second, alive, None, False)
    return out.logits[0].sum()


def _open_gates(params):
    """IC3Net: bias the gate head to "talk" so that messages flow at step 2."""
    if "gate" not in params:
        return params
    return {**params, "gate": {**params["gate"], "bias": jnp.array([-20.0, 20.0])}}


def test_gradients_flow_through_messages(model_key, harness):
    """d(agent 0's logits) / d(agent 1's earlier observation) is non-zero iff the model communicates."""
    hz = harness(model_key)
    params = _open_gates(hz.params)
    obs1, alive = _inputs((), 9)
    obs2, _ = _inputs((), 10)
    grad_fn = jax.jit(jax.grad(functools.partial(_logit_of_agent0_after_two_steps, hz.model), argnums=1))
    grad = grad_fn(params, obs1, obs2, alive)
    other = np.abs(np.asarray(grad[1:])).max()
    assert np.abs(np.asarray(grad[0])).max() > 0
    if hz.communicates:
        assert other > 1e-6
        # a dead teammate's observation gets no gradient through messages
        grad_dead = grad_fn(params, obs1, obs2, alive.at[1].set(False))
        assert np.abs(np.asarray(grad_dead[1])).max() == 0
    else:
        assert other == 0


def test_carry_persists_and_resets(model_key, harness):
    hz = harness(model_key)
    batch = (2,)
    carry0 = hz.model.initial_carry(batch, N)
    assert all(np.all(np.asarray(x) == 0) for x in jax.tree.leaves(carry0))
    carry = carry0
    for seed in range(3):
        obs, alive = _inputs(batch, 20 + seed)
        carry, _ = hz.step(hz.params, carry, obs, alive, None, train=False)
    obs, alive = _inputs(batch, 30)
    _, continued = hz.step(hz.params, carry, obs, alive, None, train=False)
    _, fresh = hz.step(hz.params, carry0, obs, alive, None, train=False)
    # the state carried over three steps changes the output
    assert not np.allclose(continued.logits, fresh.logits)
    # trainer-style reset of batch element 0 only
    reset = jnp.array([True, False])
    reset_carry = jax.tree.map(
        lambda c0, c: jnp.where(reset.reshape(reset.shape + (1,) * (c.ndim - 1)), c0, c), carry0, carry
    )
    _, out = hz.step(hz.params, reset_carry, obs, alive, None, train=False)
    for name, value in _outputs(out).items():
        np.testing.assert_allclose(value[0], _outputs(fresh)[name][0], atol=1e-6, err_msg=name)
        np.testing.assert_allclose(value[1], _outputs(continued)[name][1], atol=1e-6, err_msg=name)


def test_bad_inputs_raise_clear_errors(model_key, harness):
    hz = harness(model_key)
    name = hz.model.name
    carry = hz.model.initial_carry((2,), N)
    obs, alive = _inputs((2,), 0)
    with pytest.raises(ValueError, match=f"{name}.apply: obs must be"):
        hz.model.apply(hz.params, carry, obs[..., :-1], alive, None, False)
    with pytest.raises(ValueError, match="alive must be"):
        hz.model.apply(hz.params, carry, obs, alive[..., :-1], None, False)
    with pytest.raises(ValueError, match=r"carry\.h must have shape"):
        hz.model.apply(hz.params, hz.model.initial_carry((3,), N), obs, alive, None, False)
    with pytest.raises(TypeError, match="carry must be a"):
        hz.model.apply(hz.params, {"h": carry.h}, obs, alive, None, False)
    with pytest.raises(TypeError, match="train must be a Python bool"):
        hz.model.apply(hz.params, carry, obs, alive, None, jnp.array(True))
    with pytest.raises(ValueError, match="gate_action"):
        cfg = hz.model.config
        replays_gates = getattr(cfg, "gate", None) == "learned" and cfg.gate_mode == "sample"
        bad_shape = (2, N + 1) if replays_gates else (2, N)  # accepted there, so give a wrong shape
        hz.model.apply(hz.params, carry, obs, alive, None, False, gate_action=jnp.zeros(bad_shape))
    with pytest.raises(TypeError, match="no config field"):
        make(name, hidden=3)
    with pytest.raises(ValueError, match="lstm_units must be >= 1"):
        make(name, lstm_units=0)
    with pytest.raises(ValueError, match="num_agents must be >= 1"):
        hz.model.initial_carry((2,), 0)
    with pytest.raises(ValueError, match="obs_dim must be >= 1"):
        hz.model.init(jax.random.key(0), 0, ACT, N)
    with pytest.raises(ValueError, match="batch_shape must be ints"):
        hz.model.initial_carry((2.5,), N)
    # numpy integers (e.g. from space shapes) are fine
    np_carry = hz.model.initial_carry(np.int64(2), np.int64(N))
    assert jax.tree.map(jnp.shape, np_carry) == jax.tree.map(jnp.shape, carry)


def test_config_validation():
    with pytest.raises(ValueError, match="unknown model"):
        make("sarnett")
    with pytest.raises(ValueError, match="SARNetConfig.memory_keep"):
        make("sarnet", memory_keep=0.0)
    with pytest.raises(ValueError, match="SARNetConfig.attention must be one of"):
        make("sarnet", attention="additive")
    with pytest.raises(ValueError, match="TarMACConfig.rounds"):
        make("tarmac", rounds=0)
    with pytest.raises(ValueError, match="IC3NetConfig.gate must be one of"):
        make("ic3net", gate="sometimes")
    with pytest.raises(ValueError, match="IC3NetConfig.gate_temperature"):
        make("ic3net", gate_temperature=0.0)
    # the models share the configs' validators (sarnet_jax.validation): the same error type and wording
    with pytest.raises(ConfigError, match=r"SARNetConfig\.encoder_units must be an int, got True"):
        make("sarnet", encoder_units=True)
    with pytest.raises(ConfigError, match=r"SARNetConfig\.read_keep must be in \(0\.0, 1\.0\], got 1\.5"):
        make("sarnet", read_keep=1.5)
    with pytest.raises(ConfigError, match=r"SARNetConfig\.memory_clip must be in \(0\.0, inf\], got -1\.0"):
        make("sarnet", memory_clip=-1.0)


def test_training_step_requires_a_key(harness):
    hz = harness("sarnet")
    with pytest.raises(ValueError, match="key is required when train=True"):
        hz.model.apply(hz.params, hz.model.initial_carry((), N), jnp.zeros((N, OBS)), jnp.ones((N,), bool), None, True)


def test_traceable_under_scan_and_seed_vmap(model_key, harness):
    """Shape-level checks (no compilation): ``lax.scan`` over time keeps the carry
    type, and ``init`` vmaps over seeds."""
    hz = harness(model_key)
    carry0 = hz.model.initial_carry((2,), N)
    obs = jnp.zeros((3, 2, N, OBS))
    alive = jnp.ones((2, N), bool)

    def unroll(params, carry, obs, key):
        def body(carry, inputs):
            obs_t, key_t = inputs
            carry, out = hz.model.apply(params, carry, obs_t, alive, key_t, True)
            return carry, out

        return jax.lax.scan(body, carry, (obs, jax.random.split(key, obs.shape[0])))

    carry, outs = jax.eval_shape(unroll, hz.params, carry0, obs, jax.random.key(0))
    assert jax.tree.map(lambda x: (x.shape, x.dtype), carry) == jax.tree.map(lambda x: (x.shape, x.dtype), carry0)
    assert outs.logits.shape == (3, 2, N, ACT)
    seeds = jax.eval_shape(jax.vmap(lambda k: hz.model.init(k, OBS, ACT, N)), jax.random.split(jax.random.key(0), 5))
    assert all(leaf.shape[0] == 5 for leaf in jax.tree.leaves(seeds))


def test_scan_unroll_equals_stepwise_calls(harness):
    hz = harness("sarnet")
    carry0 = hz.random_carry((2,), 40)
    obs = jnp.asarray(np.random.default_rng(41).normal(size=(3, 2, N, OBS)), jnp.float32)
    alive = jnp.array([[1, 1, 0, 1], [1, 1, 1, 1]], bool)
    step = lambda carry, obs_t: hz.model.apply(hz.params, carry, obs_t, alive, None, False)  # noqa: E731
    carry_scan, outs = jax.jit(lambda c, o: jax.lax.scan(step, c, o))(carry0, obs)
    carry = carry0
    for t in range(3):
        carry, out = hz.step(hz.params, carry, obs[t], alive, None, train=False)
        np.testing.assert_allclose(outs.logits[t], out.logits, atol=1e-5)
        np.testing.assert_allclose(outs.memory[t], out.memory, atol=1e-5)
    for x, y in zip(jax.tree.leaves(carry_scan), jax.tree.leaves(carry)):
        np.testing.assert_allclose(x, y, atol=1e-5)


def test_set_gate_only_for_a_sampled_learned_gate_and_it_equals_a_replayed_gate():
    for name, kw in [("sarnet", {}), ("commnet", {}), ("ic3net", {"gate": "always"}), ("ic3net", {})]:
        assert make(name, **kw).set_gate is None, (name, kw)  # ic3net's default gate is gumbel (TD3)
    model = make("ic3net", gate="learned", gate_mode="sample", encoder_units=8, lstm_units=8)
    params = model.init(jax.random.key(0), 3, 2, 4)
    carry = model.initial_carry((5,), 4)
    obs = jax.random.normal(jax.random.key(1), (5, 4, 3))
    alive = jnp.ones((5, 4), bool)
    gate = (jax.random.uniform(jax.random.key(2), (5, 4)) < 0.5).astype(jnp.float32)
    replayed, _ = model.apply(params, carry, obs, alive, jax.random.key(3), True, gate_action=gate)
    sampled, _ = model.apply(params, carry, obs, alive, jax.random.key(3), True)
    set_ = model.set_gate(sampled, gate)
    for a, b in zip(jax.tree.leaves(set_), jax.tree.leaves(replayed)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    with pytest.raises(ValueError, match=r"set_gate: gate must have the carry's shape \(5, 4\)"):
        model.set_gate(sampled, gate[:, :2])
    with pytest.raises(TypeError, match="set_gate: carry must be a IC3NetCarry"):
        model.set_gate(make("commnet").initial_carry((5,), 4), gate)
