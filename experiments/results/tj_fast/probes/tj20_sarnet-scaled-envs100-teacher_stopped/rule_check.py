"""Crash-free rate of the centralised yielding rule (or always-GAS) on a junction.

usage: python rule_check.py ENV ADD_RATE [rule|gas]; 500 episodes of the env's length, seed 0.
"""

import sys

import jax
import jax.numpy as jnp

import envs
from envs.traffic_junction.teacher import yield_rule


def main(name: str, rate: float, policy: str) -> None:
    env, params = envs.make(name, add_rate=rate)

    def episode(key):
        k0, key = jax.random.split(key)
        _, state = env.reset(k0, params)

        def body(carry, k):
            state, crashed = carry
            a = yield_rule(env, state)
            a = a if policy == "rule" else jnp.zeros_like(a)
            _, state, _, _, _, info = env.step(k, state, {"agents": a}, params)
            return (state, crashed | (info["crashes"].sum() > 0)), None

        (_, crashed), _ = jax.lax.scan(body, (state, False), jax.random.split(key, params.max_steps))
        return crashed

    crashed = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(0), 500))
    print(f"{name} add rate {rate} {policy}: crash-free {1 - float(crashed.mean()):.3f} over 500 episodes")


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3] if len(sys.argv) > 3 else "rule")
