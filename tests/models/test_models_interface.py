"""Contract tests run on every registered communication architecture.

Shapes are tiny (N = 4 agents, widths <= 8) and each model's jitted step is
built once per module (``_harness``) so the suite stays fast on CPU.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sarnet_jax.models import ModelOutput, make, registered

N, OBS, ACT = 4, 5, 3
W = dict(encoder_units=8, lstm_units=8)

# Every registered name is tested under these (small) configs; variants use "name:tag".
CONFIGS: dict[str, tuple[str, dict]] = {
    "sarnet": ("sarnet", dict(W, query_units=4, value_units=4, action_units=8)),
    "rmaddpg": ("rmaddpg", W),
    "none": ("none", W),
}
COMMUNICATING = [k for k, (name, _) in CONFIGS.items() if name not in ("rmaddpg", "none")]


def test_every_registered_model_is_covered():
    assert {name for name, _ in CONFIGS.values()} == set(registered())


class Harness:
    """A model with fixed parameters and module-level jitted steps."""

    def __init__(self, key: str):
        name, config = CONFIGS[key]
        self.model = make(name, **config)
        self.params = self.model.init(jax.random.key(0), OBS, ACT, N)
        # perturb the parameters so that biases are non-zero and attention is not uniform
        leaves, treedef = jax.tree.flatten(self.params)
        keys = jax.random.split(jax.random.key(1), len(leaves))
        self.params = jax.tree.unflatten(
            treedef, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
        )
        self.traces = 0

        def step(params, carry, obs, alive, key, train):
            self.traces += 1
            return self.model.apply(params, carry, obs, alive, key, train)

        self.step = jax.jit(step, static_argnames="train")

    def random_carry(self, batch_shape, seed):
        zero = self.model.initial_carry(batch_shape, N)
        rng = np.random.default_rng(seed)
        # gate leaves are 0/1 decisions; everything else is a continuous state
        return jax.tree_util.tree_map_with_path(
            lambda path, x: jnp.asarray(
                rng.integers(0, 2, x.shape) if "gate" in jax.tree_util.keystr(path) else 0.5 * rng.normal(size=x.shape),
                jnp.float32,
            ),
            zero,
        )


@functools.cache
def _harness(key: str) -> Harness:
    return Harness(key)


def _inputs(batch_shape, seed, dead=()):
    rng = np.random.default_rng(seed)
    obs = jnp.asarray(rng.normal(size=(*batch_shape, N, OBS)), jnp.float32)
    alive = np.ones((*batch_shape, N), bool)
    for agent in dead:
        alive[..., agent] = False
    return obs, jnp.asarray(alive)


def _outputs(out: ModelOutput) -> dict[str, jax.Array]:
    return {k: v for k, v in vars(out).items() if v is not None}


@pytest.mark.parametrize("key", list(CONFIGS))
def test_shapes_dtypes_jit_and_vmap(key):
    hz = _harness(key)
    batch = (2, 3)
    obs, alive = _inputs(batch, 0, dead=(1,))
    carry0 = hz.model.initial_carry(batch, N)
    carry, out = hz.step(hz.params, carry0, obs, alive, jax.random.key(0), train=True)
    assert jax.tree.structure(carry) == jax.tree.structure(carry0)
    for new, old in zip(jax.tree.leaves(carry), jax.tree.leaves(carry0)):
        assert new.shape == old.shape and new.dtype == old.dtype == jnp.float32
        assert new.shape[: len(batch) + 1] == (*batch, N)
    assert out.logits.shape == (*batch, N, ACT) and out.logits.dtype == jnp.float32
    assert out.value.shape == (*batch, N) and out.value.dtype == jnp.float32
    if out.attention is not None:
        assert out.attention.shape == (*batch, N, N)
    for name in ("gate", "gate_log_prob"):
        if getattr(out, name) is not None:
            assert getattr(out, name).shape == (*batch, N)
    if out.gate_logits is not None:
        assert out.gate_logits.shape == (*batch, N, 2)
    # unbatched call and vmap over the leading axis agree with the batched call
    eval_step = functools.partial(hz.model.apply, key=None, train=False)
    _, batched = jax.jit(eval_step)(hz.params, carry0, obs, alive)
    _, mapped = jax.jit(jax.vmap(eval_step, in_axes=(None, 0, 0, 0)))(hz.params, carry0, obs, alive)
    _, single = jax.jit(eval_step)(hz.params, jax.tree.map(lambda x: x[1, 2], carry0), obs[1, 2], alive[1, 2])
    for name, value in _outputs(batched).items():
        np.testing.assert_allclose(_outputs(mapped)[name], value, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(_outputs(single)[name], value[1, 2], atol=1e-5, err_msg=name)


@pytest.mark.parametrize("key", list(CONFIGS))
def test_second_call_does_not_recompile(key):
    hz = Harness(key)  # fresh trace counter
    carry = hz.model.initial_carry((3,), N)
    for seed in range(3):
        obs, alive = _inputs((3,), seed, dead=(seed % N,))
        carry, _ = hz.step(hz.params, carry, obs, alive, jax.random.key(seed), train=False)
    assert hz.traces == 1


@pytest.mark.parametrize("key", list(CONFIGS))
def test_eval_is_deterministic(key):
    hz = _harness(key)
    obs, alive = _inputs((3,), 1, dead=(2,))
    carry = hz.random_carry((3,), 0)
    a = hz.step(hz.params, carry, obs, alive, jax.random.key(0), train=False)
    b = hz.step(hz.params, carry, obs, alive, jax.random.key(1), train=False)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)
    # and train=True is a pure function of the key
    c = hz.step(hz.params, carry, obs, alive, jax.random.key(7), train=True)
    d = hz.step(hz.params, carry, obs, alive, jax.random.key(7), train=True)
    for x, y in zip(jax.tree.leaves(c), jax.tree.leaves(d)):
        np.testing.assert_array_equal(x, y)


def _two_steps(hz, carry, obs_pair, alive_pair):
    outs = []
    for obs, alive in zip(obs_pair, alive_pair):
        carry, out = hz.step(hz.params, carry, obs, alive, None, train=False)
        outs.append(out)
    return carry, outs


@pytest.mark.parametrize("key", list(CONFIGS))
def test_permutation_equivariance(key):
    hz = _harness(key)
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


@pytest.mark.parametrize("key", list(CONFIGS))
def test_dead_agent_is_isolated(key):
    """Nothing about a dead agent (its observation or its recurrent state) reaches anyone else."""
    hz = _harness(key)
    dead = 2
    others = np.array([i for i in range(N) if i != dead])
    obs, alive = _inputs((3,), 6, dead=(dead,))
    carry = hz.random_carry((3,), 7)
    rng = np.random.default_rng(8)
    obs_b = obs.at[:, dead].set(jnp.asarray(rng.normal(size=(3, OBS)) * 3.0, jnp.float32))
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


def _logit_of_agent0_after_two_steps(hz, obs_first, obs_second, alive):
    carry = hz.model.initial_carry((), N)
    carry, _ = hz.model.apply(hz.params, carry, obs_first, alive, None, False)
    _, out = hz.model.apply(hz.params, carry, obs_second, alive, None, False)
    return out.logits[0].sum()


@pytest.mark.parametrize("key", list(CONFIGS))
def test_gradients_flow_through_messages(key):
    """d(agent 0's logits) / d(agent 1's earlier observation) is non-zero iff the model communicates."""
    hz = _harness(key)
    obs1, alive = _inputs((), 9)
    obs2, _ = _inputs((), 10)
    grad = jax.jit(jax.grad(functools.partial(_logit_of_agent0_after_two_steps, hz), argnums=0))(obs1, obs2, alive)
    other = np.abs(np.asarray(grad[1:])).max()
    assert np.abs(np.asarray(grad[0])).max() > 0
    if key in COMMUNICATING:
        assert other > 1e-6
        # and the gradient reaches the shared encoder through other agents' messages only when they are alive
        alive_dead = alive.at[1].set(False)
        grad_dead = jax.jit(jax.grad(functools.partial(_logit_of_agent0_after_two_steps, hz), argnums=0))(
            obs1, obs2, alive_dead
        )
        assert np.abs(np.asarray(grad_dead[1])).max() == 0
    else:
        assert other == 0


@pytest.mark.parametrize("key", list(CONFIGS))
def test_carry_persists_and_resets(key):
    hz = _harness(key)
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


@pytest.mark.parametrize("key", ["sarnet", "rmaddpg"])
def test_bad_inputs_raise_clear_errors(key):
    hz = _harness(key)
    carry = hz.model.initial_carry((2,), N)
    obs, alive = _inputs((2,), 0)
    with pytest.raises(ValueError, match="obs must be"):
        hz.model.apply(hz.params, carry, obs[..., :-1], alive, None, False)
    with pytest.raises(ValueError, match="alive must be"):
        hz.model.apply(hz.params, carry, obs, alive[..., :-1], None, False)
    with pytest.raises(ValueError, match=r"carry\.h must have shape"):
        hz.model.apply(hz.params, hz.model.initial_carry((3,), N), obs, alive, None, False)
    with pytest.raises(TypeError, match="train must be a Python bool"):
        hz.model.apply(hz.params, carry, obs, alive, None, jnp.array(True))
    with pytest.raises(ValueError, match="gate_action"):
        hz.model.apply(hz.params, carry, obs, alive, None, False, gate_action=jnp.zeros((2, N)))
    with pytest.raises(TypeError, match="no config field"):
        make(CONFIGS[key][0], hidden=3)
    with pytest.raises(ValueError, match="lstm_units must be a positive int"):
        make(CONFIGS[key][0], lstm_units=0)
    with pytest.raises(ValueError, match="unknown model"):
        make("sarnett")


def test_sarnet_config_validation():
    with pytest.raises(ValueError, match="memory_keep"):
        make("sarnet", memory_keep=0.0)
    with pytest.raises(ValueError, match="attention must be one of"):
        make("sarnet", attention="additive")
    model = make("sarnet")
    with pytest.raises(ValueError, match="key is required when train=True"):
        model.apply(
            model.init(jax.random.key(0), OBS, ACT, N), model.initial_carry((), N),
            jnp.zeros((N, OBS)), jnp.ones((N,), bool), None, True,
        )
