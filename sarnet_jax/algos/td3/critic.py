"""Per-agent twin centralised critics: Dense(U) ReLU → GRU(U) → Dense(1).

Each agent ``p`` of every team has two critics ``Q_p1, Q_p2`` over the
concatenated observations and actions of *all* agents (both teams); they never
see messages (``sarnet_original.md`` §2.5). All ``N × 2`` critics are one
parameter pytree with leading axes ``[N, 2]`` and are evaluated with
``jax.vmap``, never a Python loop over agents.

The GRU follows TF1's ``GRUCell`` (the original's): gates
``r, u = σ([x; h] W_g + b_g)`` with ``b_g`` initialised to 1,
``c = tanh([x; r ⊙ h] W_c + b_c)``, ``h' = u ⊙ h + (1 − u) ⊙ c``. The input
halves of ``W_g``/``W_c`` are applied to a whole sequence at once (one large
matmul) and only the recurrent halves run inside the time scan.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp

CriticParams = dict[str, jax.Array]


def _glorot(key: jax.Array, shape: tuple[int, int]) -> jax.Array:
    limit = jnp.sqrt(6.0 / (shape[0] + shape[1]))
    return jax.random.uniform(key, shape, jnp.float32, -limit, limit)


def critic_init_one(key: jax.Array, input_dim: int, units: int) -> CriticParams:
    """One critic: ``w_in [D, U]``, ``w_gx/w_gh [U, 2U]`` (reset, update),
    ``w_cx/w_ch [U, U]``, ``w_out [U]`` and biases."""
    k_in, k_g, k_c, k_out = jax.random.split(key, 4)
    gates = _glorot(k_g, (2 * units, 2 * units))  # TF kernel over [x; h]
    cand = _glorot(k_c, (2 * units, units))
    limit_out = jnp.sqrt(6.0 / (units + 1))
    return {
        "w_in": _glorot(k_in, (input_dim, units)),
        "b_in": jnp.zeros((units,)),
        "w_gx": gates[:units],
        "w_gh": gates[units:],
        "b_g": jnp.ones((2 * units,)),
        "w_cx": cand[:units],
        "w_ch": cand[units:],
        "b_c": jnp.zeros((units,)),
        "w_out": jax.random.uniform(k_out, (units,), jnp.float32, -limit_out, limit_out),
        "b_out": jnp.zeros(()),
    }


def critic_init(key: jax.Array, input_dim: int, units: int, num_agents: int) -> CriticParams:
    """All critics: every leaf ``[N, 2, ...]`` (agent, twin)."""
    keys = jax.random.split(key, num_agents * 2).reshape(num_agents, 2)
    return jax.vmap(jax.vmap(lambda k: critic_init_one(k, input_dim, units)))(keys)


def critic_input(obs: Mapping[str, jax.Array], actions: Mapping[str, jax.Array], teams: Sequence[str]) -> jax.Array:
    """``[..., D]``: for each team in order and each of its agents, ``[o_j; a_j]``.

    ``obs[team]: [..., n, obs_dim]``, ``actions[team]: [..., n, A]``;
    ``D = Σ_team n · (obs_dim + A)``."""
    parts = []
    for team in teams:
        o, a = obs[team], actions[team]
        both = jnp.concatenate([o, a.astype(o.dtype)], axis=-1)
        parts.append(both.reshape(*both.shape[:-2], -1))
    return jnp.concatenate(parts, axis=-1)


def _project_inputs(params: CriticParams, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Input-side pre-activations for a whole sequence: ``x: [..., D]`` →
    (``[..., 2U]`` gate part, ``[..., U]`` candidate part)."""
    e = jax.nn.relu(x @ params["w_in"] + params["b_in"])
    return e @ params["w_gx"] + params["b_g"], e @ params["w_cx"] + params["b_c"]


def _gru(params: CriticParams, h: jax.Array, gx: jax.Array, cx: jax.Array) -> jax.Array:
    r, u = jnp.split(jax.nn.sigmoid(gx + h @ params["w_gh"]), 2, axis=-1)
    c = jnp.tanh(cx + (r * h) @ params["w_ch"])
    return u * h + (1.0 - u) * c


def critic_step_one(params: CriticParams, h: jax.Array, x: jax.Array) -> jax.Array:
    """One step of one critic's GRU: ``h: [..., U]``, ``x: [..., D]`` → ``h'``."""
    gx, cx = _project_inputs(params, x)
    return _gru(params, h, gx, cx)


def critic_unroll_one(params: CriticParams, h0: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One critic over a sequence from ``h0: [B, U]``, ``x: [T, B, D]``.

    Returns ``(q [T, B], h [T, B, U])``, ``h[t]`` the state after step t."""
    gx, cx = _project_inputs(params, x)

    def body(h, inputs):
        h = _gru(params, h, *inputs)
        return h, h

    _, hs = jax.lax.scan(body, h0, (gx, cx))
    return hs @ params["w_out"] + params["b_out"], hs


def twin_unroll(params: CriticParams, h0: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Both critics of one agent: params leaves ``[2, ...]``, ``h0: [B, 2, U]``,
    ``x: [T, B, D]`` → ``(q [2, T, B], h [2, T, B, U])``."""
    return jax.vmap(critic_unroll_one, in_axes=(0, 1, None))(params, h0, x)


def critic_step_all(params: CriticParams, h: jax.Array, x: jax.Array) -> jax.Array:
    """Advance every agent's twin critic states one step (used while acting).

    ``params`` leaves ``[N, 2, ...]``, ``h: [E, N, 2, U]``, ``x: [E, D]`` (the
    same global input for every agent) → ``[E, N, 2, U]``."""
    step = jax.vmap(jax.vmap(critic_step_one, in_axes=(0, 1, None), out_axes=1), in_axes=(0, 1, None), out_axes=1)
    return step(params, h, x)
