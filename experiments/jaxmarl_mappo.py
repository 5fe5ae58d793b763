"""Run JaxMARL's own MAPPO baseline on this machine and record its learning curve.

The MAPPO side of the side-by-side in :mod:`experiments.jaxmarl_spread`. This
file holds none of JaxMARL's code: it loads ``baselines/MAPPO/mappo_rnn_mpe.py``
and its YAML config from a JaxMARL checkout you point it at, stands in for the
three packages that file imports only for its command line and logging
(``hydra``, ``omegaconf``, ``wandb``: its default config logs nothing anyway,
``WANDB_MODE: disabled``), calls its ``make_train(config)`` under ``jax.jit``
as its ``main`` does, and records every value its in-jit callback logs
together with the host wall clock since the call started (compilation
included, as ``sarnet-jax train``'s ``wall_s``).

    git clone https://github.com/FLAIROx/JaxMARL /tmp/JaxMARL
    python -m experiments.jaxmarl_mappo --jaxmarl-repo /tmp/JaxMARL --out mappo.json

The curve's ``returns`` is the file's own logged value: the mean over agents
and environments of the last finished episode's return, with JaxMARL's
``MPELogWrapper`` convention of every reward multiplied by the number of
agents (for ``MPE_simple_spread_v3``, where the agents' rewards differ only
by their own collisions, about the team's summed return). ``env_step`` counts
vectorised environment steps, as our ``env_steps`` does. After training, the
trained actor (the file's own ``ActorRNN``) plays ``--eval-episodes`` episodes
of JaxMARL's environment, sampled and greedy (:func:`evaluate_actor`), for the
per-agent episode return without the ×N.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import sys
import time
import types
from pathlib import Path
from typing import Any

import jax
import numpy as np

BASELINE = Path("baselines/MAPPO/mappo_rnn_mpe.py")
CONFIG = Path("baselines/MAPPO/config/mappo_homogenous_rnn_mpe.yaml")


class _Recorder:
    """Stands in for ``wandb``: keeps each logged dict with its wall-clock time."""

    def __init__(self) -> None:
        self.rows: list[dict[str, float]] = []
        self.start = time.perf_counter()

    def init(self, *args: Any, **kwargs: Any) -> None:
        return None

    def log(self, values: dict[str, Any]) -> None:
        row = {"wall_s": time.perf_counter() - self.start}
        row.update({k: float(np.asarray(v)) for k, v in values.items() if np.asarray(v).size == 1})
        self.rows.append(row)


def _stub_modules(recorder: _Recorder) -> dict[str, types.ModuleType]:
    """Minimal ``hydra``/``omegaconf`` modules where the real ones are absent,
    and always a ``wandb`` that records through ``recorder`` (the baseline
    imports all three at module level). Returns them by name."""
    stubs: dict[str, types.ModuleType] = {}
    if importlib.util.find_spec("hydra") is None:
        stubs["hydra"] = types.ModuleType("hydra")
        stubs["hydra"].main = lambda **kwargs: lambda fn: fn
    if importlib.util.find_spec("omegaconf") is None:
        stubs["omegaconf"] = types.ModuleType("omegaconf")
        stubs["omegaconf"].OmegaConf = types.SimpleNamespace(to_container=lambda c: dict(c))
    stubs["wandb"] = types.ModuleType("wandb")
    stubs["wandb"].init, stubs["wandb"].log = recorder.init, recorder.log
    return stubs


def load_baseline(repo: Path, recorder: _Recorder) -> types.ModuleType:
    """Import ``mappo_rnn_mpe.py`` from the checkout ``repo`` with the stand-in
    modules visible only while it is imported (it keeps its own references)."""
    path = repo / BASELINE
    if not path.is_file():
        raise SystemExit(f"jaxmarl_mappo: {path} does not exist; --jaxmarl-repo must be a JaxMARL checkout")
    stubs = _stub_modules(recorder)
    saved = {name: sys.modules.get(name) for name in stubs}
    sys.modules.update(stubs)
    try:
        spec = importlib.util.spec_from_file_location("jaxmarl_mappo_rnn_mpe", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        for name, previous in saved.items():
            if previous is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = previous
    return module


def load_config(repo: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    import yaml

    config = yaml.safe_load((repo / CONFIG).read_text())
    # OmegaConf (Hydra's loader) reads "2e-3" as a float where PyYAML keeps a string
    for key, value in config.items():
        if isinstance(value, str):
            try:
                config[key] = float(value)
            except ValueError:
                pass
    config.update(overrides)
    return config


def evaluate_actor(
    module: types.ModuleType,
    config: dict[str, Any],
    actor_params: Any,
    key: jax.Array,
    episodes: int = 1000,
    greedy: bool = False,
) -> float:
    """The per-agent episode return (no ×N) of the baseline's trained actor
    over ``episodes`` episodes of one episode length each, run with the
    baseline's own ``ActorRNN`` and ``jaxmarl.make``; actions sampled from
    its categorical (as it trains) or the argmax (``greedy``)."""
    import jax.numpy as jnp
    import jaxmarl

    env = jaxmarl.make(config["ENV_NAME"], **config.get("ENV_KWARGS", {}))
    actor = module.ActorRNN(env.action_space(env.agents[0]).n, config=config)
    n, steps = env.num_agents, int(env.max_steps)
    key_reset, key_run = jax.random.split(key)
    obs, state = jax.vmap(env.reset)(jax.random.split(key_reset, episodes))
    hidden = jnp.zeros((n * episodes, int(config["GRU_HIDDEN_DIM"])))

    def step(carry, k):
        obs, state, hidden, total = carry
        k_act, k_env = jax.random.split(k)
        x = jnp.stack([obs[a] for a in env.agents]).reshape((n * episodes, -1))
        hidden, pi = actor.apply(actor_params, hidden, (x[None], jnp.zeros((1, n * episodes), bool)))
        action = jnp.argmax(pi.logits, -1) if greedy else pi.sample(seed=k_act)
        action = action.reshape((n, episodes))
        obs, state, reward, _, _ = jax.vmap(env.step)(
            jax.random.split(k_env, episodes), state, {a: action[i] for i, a in enumerate(env.agents)}
        )
        return (obs, state, hidden, total + jnp.stack([reward[a] for a in env.agents])), None

    start = (obs, state, hidden, jnp.zeros((n, episodes)))
    (_, _, _, total), _ = jax.lax.scan(step, start, jax.random.split(key_run, steps))
    return float(jnp.mean(total))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jaxmarl-repo", type=Path, required=True, help="a JaxMARL checkout")
    ap.add_argument(
        "--total-timesteps", type=float, default=None, help="override TOTAL_TIMESTEPS (default: the YAML's)"
    )
    ap.add_argument("--seed", type=int, default=None, help="override SEED (default: the YAML's)")
    ap.add_argument("--out", type=Path, required=True, help="JSON file to write")
    ap.add_argument(
        "--eval-episodes", type=int, default=1000, help="evaluation episodes of the trained actor (0: none)"
    )
    args = ap.parse_args(argv)
    overrides: dict[str, Any] = {"WANDB_MODE": "disabled"}
    if args.total_timesteps is not None:
        overrides["TOTAL_TIMESTEPS"] = args.total_timesteps
    if args.seed is not None:
        overrides["SEED"] = args.seed
    recorder = _Recorder()
    module = load_baseline(args.jaxmarl_repo, recorder)
    config = load_config(args.jaxmarl_repo, overrides)
    logged_config = dict(config)
    recorder.start = time.perf_counter()
    out = jax.jit(module.make_train(config))(jax.random.PRNGKey(int(config["SEED"])))
    jax.block_until_ready(out)
    wall = time.perf_counter() - recorder.start
    commit = _git_head(args.jaxmarl_repo)
    evaluation = None
    if args.eval_episodes > 0:
        # the baseline returns {"runner_state": ((train_states, env_state, obs, done, hstates, rng), updates)}
        actor_params = out["runner_state"][0][0][0].params
        key = jax.random.PRNGKey(10_000 + int(config["SEED"]))
        evaluation = {
            "episodes": args.eval_episodes,
            **{
                mode: evaluate_actor(module, config, actor_params, key, args.eval_episodes, greedy=mode == "greedy")
                for mode in ("sampled", "greedy")
            },
        }
    result = {
        "what": "JaxMARL's baselines/MAPPO/mappo_rnn_mpe.py, run by experiments/jaxmarl_mappo.py",
        "command": " ".join(sys.argv),
        "jaxmarl_commit": commit,
        "config": logged_config,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "devices": [str(d) for d in jax.devices()],
        "wall_time_s": wall,
        "evaluation_per_agent_return": evaluation,
        "curve": recorder.rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    last = recorder.rows[-1] if recorder.rows else {}
    print(
        f"jaxmarl_mappo: {len(recorder.rows)} updates in {wall:.0f} s; last returns {last.get('returns')}; "
        f"evaluation (per-agent return) {evaluation}"
    )
    return 0


def _git_head(repo: Path) -> str | None:
    import subprocess

    try:
        return subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


if __name__ == "__main__":
    raise SystemExit(main())
