"""Twin centralised critics: Dense(U) ReLU → GRU(U) → Dense(1).

Each agent ``p`` of every team has two critics ``Q_p1, Q_p2`` over the
concatenated observations and actions of *all* agents (both teams); they never
see messages (``sarnet_original.md`` §2.5). Two layouts (``TD3Config.critic_arch``):

- ``"per_agent"`` (the original): all ``N × 2`` critics are one parameter
  pytree with leading axes ``[N, 2]``, evaluated with ``jax.vmap``, never a
  Python loop over agents; the recurrent state is ``[..., N, 2, U]``.
- ``"shared_trunk"`` (a deviation): one twin trunk (Dense + GRU, leaves
  ``[2, ...]``) shared by every agent, with a linear head per agent and twin
  (``heads: w_out [N, 2, U], b_out [N, 2]``): ``Q_pk = w_pk · GRU_k(x) + b_pk``.
  The critics' input is the same global ``x`` for every agent, so on one
  batch the trunk runs once instead of ``N`` times; the recurrent state is the
  trunk's, ``[..., 1, 2, U]`` (one state group). Which layout a pytree has is
  read from its structure (:func:`is_shared_trunk`).

The GRU follows TF1's ``GRUCell`` (the original's): gates
``r, u = σ([x; h] W_g + b_g)`` with ``b_g`` initialised to 1,
``c = tanh([x; r ⊙ h] W_c + b_c)``, ``h' = u ⊙ h + (1 − u) ⊙ c``. The input
halves of ``W_g``/``W_c`` are applied to a whole sequence at once (one large
matmul) and only the recurrent halves run inside the time scan.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp

from sarnet_jax.algos.td3.config import CRITIC_ARCHS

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


_HEAD = ("w_out", "b_out")


def critic_init(
    key: jax.Array, input_dim: int, units: int, num_agents: int, arch: str = "per_agent"
) -> CriticParams | dict[str, CriticParams]:
    """All critics. ``"per_agent"``: every leaf ``[N, 2, ...]`` (agent, twin).
    ``"shared_trunk"``: ``{"trunk": leaves [2, ...], "heads": {"w_out": [N, 2, U],
    "b_out": [N, 2]}}``, the heads initialised as the per-agent output layers."""
    keys = jax.random.split(key, num_agents * 2).reshape(num_agents, 2)
    every = jax.vmap(jax.vmap(lambda k: critic_init_one(k, input_dim, units)))(keys)
    if arch == "per_agent":
        return every
    if arch != "shared_trunk":
        raise ValueError(f"critic_init: arch must be one of {CRITIC_ARCHS}, got {arch!r}")
    # the trunk is agent 0's pair of critics without the output layer; each agent keeps its own head
    trunk = {k: v[0] for k, v in every.items() if k not in _HEAD}
    return {"trunk": trunk, "heads": {k: every[k] for k in _HEAD}}


def is_shared_trunk(params: Any) -> bool:
    """Whether a critic pytree has the ``"shared_trunk"`` layout."""
    return isinstance(params, Mapping) and "heads" in params


def map_critic_vars(fn: Callable[..., Any], params: Any, *trees: Any, outputs: int | None = None) -> Any:
    """Apply ``fn`` to each critic's own variables: vmapped over ``[N, 2]`` for
    per-agent leaves and the heads, over ``[2]`` for the trunk. ``trees``
    share ``params``' structure (gradients, optimiser states). ``outputs``:
    the length of the tuple ``fn`` returns, if it returns several trees (an
    optimiser step's ``(params, state)``); each is reassembled on its own.
    Used for the per-critic optimiser (its per-variable clip sees one
    critic's, or one trunk twin's, variables)."""
    both = lambda f: jax.vmap(jax.vmap(f))  # noqa: E731
    if not is_shared_trunk(params):
        return both(fn)(params, *trees)
    trunk = jax.vmap(fn)(params["trunk"], *(t["trunk"] for t in trees))
    heads = both(fn)(params["heads"], *(t["heads"] for t in trees))
    if outputs is None:
        return {"trunk": trunk, "heads": heads}
    return tuple({"trunk": trunk[i], "heads": heads[i]} for i in range(outputs))


def agent_critic(params: Any, agents: slice, twin: int) -> CriticParams:
    """The ``twin``-th critic of each agent in ``agents``, stacked ``[n, ...]``
    as one-critic pytrees (the trunk repeated for the shared layout)."""
    if not is_shared_trunk(params):
        return jax.tree.map(lambda p: p[agents, twin], params)
    heads = {k: v[agents, twin] for k, v in params["heads"].items()}
    n = heads["b_out"].shape[0]
    trunk = jax.tree.map(lambda p: jnp.broadcast_to(p[twin], (n,) + p.shape[1:]), params["trunk"])
    return {**trunk, **heads}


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


def critic_hidden_unroll(params: CriticParams, h0: jax.Array, x: jax.Array) -> jax.Array:
    """One critic's GRU over a sequence from ``h0: [B, U]``, ``x: [T, B, D]``:
    ``h [T, B, U]``, ``h[t]`` the state after step t (no output layer read)."""
    gx, cx = _project_inputs(params, x)

    def body(h, inputs):
        h = _gru(params, h, *inputs)
        return h, h

    _, hs = jax.lax.scan(body, h0, (gx, cx))
    return hs


def critic_unroll_one(params: CriticParams, h0: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """One critic over a sequence from ``h0: [B, U]``, ``x: [T, B, D]``.

    Returns ``(q [T, B], h [T, B, U])``, ``h[t]`` the state after step t."""
    hs = critic_hidden_unroll(params, h0, x)
    return hs @ params["w_out"] + params["b_out"], hs


def twin_unroll(params: CriticParams, h0: jax.Array, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Both critics of one agent: params leaves ``[2, ...]``, ``h0: [B, 2, U]``,
    ``x: [T, B, D]`` → ``(q [2, T, B], h [2, T, B, U])``."""
    return jax.vmap(critic_unroll_one, in_axes=(0, 1, None))(params, h0, x)


def twin_q_all(params: Any, h0: jax.Array, x: jax.Array) -> jax.Array:
    """Every agent's twin Q values on the batches ``x: [T, N_b, B, D]`` from
    the states ``h0: [N_b, B, 2, U]`` (agent p's own critics' state in batch p,
    or the trunk's): ``q [N, 2, T, B]``, agent p's critics on batch p (on the
    one batch when ``N_b = 1``).

    Per-agent critics need ``N_b = N`` (broadcast a shared batch first); the
    shared trunk runs once per batch and every head reads its agent's batch."""
    if not is_shared_trunk(params):
        return jax.vmap(twin_unroll, in_axes=(0, 0, 1))(params, h0, x)[0]
    hs = jax.vmap(lambda h, xb: jax.vmap(critic_hidden_unroll, in_axes=(0, 1, None))(params["trunk"], h, xb))(
        h0, jnp.moveaxis(x, 1, 0)
    )  # [N_b, 2, T, B, U]
    heads = params["heads"]
    if hs.shape[0] == 1:  # one batch: every head on it
        q = jnp.einsum("ktbu,pku->pktb", hs[0], heads["w_out"])
    else:
        q = jnp.einsum("pktbu,pku->pktb", hs, heads["w_out"])
    return q + heads["b_out"][:, :, None, None]


def critic_step_all(params: Any, h: jax.Array, x: jax.Array) -> jax.Array:
    """Advance the critic states one step (used while acting).

    Per-agent: leaves ``[N, 2, ...]``, ``h: [E, N, 2, U]``, ``x: [E, D]`` (the
    same global input for every agent) → ``[E, N, 2, U]``. Shared trunk:
    ``h: [E, 1, 2, U]`` → ``[E, 1, 2, U]``."""
    twin = lambda p, hh: jax.vmap(critic_step_one, in_axes=(0, 1, None), out_axes=1)(p, hh, x)
    if is_shared_trunk(params):
        return twin(params["trunk"], h[:, 0])[:, None]
    return jax.vmap(twin, in_axes=(0, 1), out_axes=1)(params, h)
