"""Probe: PPO (the on-policy trainer's ``update="ppo"``) on cooperative navigation N = 3 with
discrete actions; prints the training return per segment and, every 5 segments, the paper-protocol
evaluation (200 episodes, sampled and greedy actions, int-truncated sums too) against wall-clock seconds.

    python experiments/ppo_cn_probe.py MODEL UNITS 'CONFIG_JSON' MINUTES ['ENV_KWARGS_JSON']

e.g. ``python experiments/ppo_cn_probe.py sarnet 64 '{"value_clip_eps": 1e6, "reward_scale": 0.05,
"learning_rate": 3e-4}' 3.5 '{"occupancy_penalty": 0.0}'``. One seed (key 0); a probe, not a preset:
see ``experiments/results/ppo_cn_probe/README.md``."""

import json
import sys
import time

import jax

import envs
from sarnet_jax import evaluate as ev
from sarnet_jax.algos.reinforce import make_trainer
from sarnet_jax.algos.reinforce.config import sarnet_preset
from sarnet_jax.algos.td3.config import TeamModel
from sarnet_jax.evaluate import reinforce_policy


def main() -> None:
    model = sys.argv[1]
    units = int(sys.argv[2])
    extra = json.loads(sys.argv[3])
    minutes = float(sys.argv[4])
    mk = {"encoder_units": units, "lstm_units": units}
    if model == "sarnet":
        mk["action_units"] = units
    mk.update(extra.pop("model_kwargs", {}))  # e.g. {"memory_keep": 1.0, "read_keep": 1.0}
    cfg = dict(
        env="cooperative_navigation",
        env_kwargs={
            "num_agents": 3,
            "discrete_actions": True,
            **json.loads(sys.argv[5] if len(sys.argv) > 5 else "{}"),
        },
        num_envs=64,
        episodes_per_update=1,
        updates_per_epoch=10,
        num_epochs=10000,
        detach_gap=20,
        eval_envs=0,
        update="ppo",
        ppo_epochs=4,
        num_minibatches=4,
        normalize_advantages=True,
        entropy_coeff=0.01,
        value_coeff=0.5,
        gamma=0.99,
        gae_lambda=0.95,
        learning_rate=1e-3,
        max_grad_norm=0.5,
        mean_ratio=0.0,
    )
    cfg.update(extra)
    config = sarnet_preset(model=TeamModel(model, mk), **cfg)
    tr = make_trainer(config)
    seg = jax.jit(tr.train_segment)
    env, params = envs.make(config.env, **config.env_kwargs)
    protocol = ev.EvalConfig(num_envs=200, num_rounds=1, truncate=True)
    evals = {
        mode: ev.make_evaluate(env, params, reinforce_policy(config, sample=mode == "sampled"), protocol)
        for mode in ("sampled", "greedy")
    }  # jitted
    r = tr.init(jax.random.key(0))
    t0 = time.time()
    r, m = seg(r)
    jax.block_until_ready(m)
    print("compile+1seg", round(time.time() - t0, 1), flush=True)
    t0 = time.time()
    i = 0
    while time.time() - t0 < minutes * 60:
        r, m = seg(r)
        m = jax.device_get(m)
        i += 1
        line = f"{time.time() - t0:7.1f}s steps {int(m['env_steps']):>9d} ret={float(m['train/return']):.2f}"
        if i % 5 == 0:
            for mode, evalf in evals.items():
                e = jax.device_get(evalf({"agents": r.train.params}, jax.random.key(i)))
                line += f" | {mode} " + " ".join(
                    f"{k.split('/')[-1]}={float(e[k]):.2f}"
                    for k in (
                        "agents/reward",
                        "agents/collisions",
                        "agents/min_dist",
                        "agents/occupied",
                        "agents/reward@int",
                    )
                    if k in e
                )
        print(line, flush=True)


if __name__ == "__main__":
    main()
