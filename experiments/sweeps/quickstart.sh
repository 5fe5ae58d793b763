#!/usr/bin/env bash
# The sweeps behind the quickstart preset (CN N=3, SARNet, TD3), run with the
# project's sweep tool; results land in experiments/results/sweeps/quickstart/.
# Usage: bash experiments/sweeps/quickstart.sh [NAME ...]   (default: all)
set -euo pipefail
cd "$(dirname "$0")/../.."
export JAX_PLATFORMS=cpu
out=experiments/results/sweeps/quickstart
base=experiments/sweeps/quickstart_small.json
metric=benchmark/agents/reward
run() {  # name, extra args...
  local name=$1; shift
  echo "== $name: $*"
  /usr/bin/time -f "$name wall %e s" python -m sarnet_jax sweep --algo td3 --config "$base" --seeds 2 \
    --metric "$metric" --last 3 --out "$out/$name" "$@"
}
names=("$@"); [ ${#names[@]} -eq 0 ] && names=(lr lr_mean gamma_temp ep25 critic_layout)
for n in "${names[@]}"; do
  case $n in
    lr) run lr --grid actor_lr=1e-3,3e-3 --grid critic_lr=1e-3,3e-3 ;;
    lr_mean) run lr_mean --set 'actor_update="mean"' --grid actor_lr=1e-3,3e-3 --grid critic_lr=1e-3,3e-3 ;;
    gamma_temp) run gamma_temp --set total_env_steps=128000 --grid gamma=0.96,0.99 --grid gumbel_temperature=0.5,1.0 ;;
    ep25) run ep25 --set 'env_kwargs={"num_agents": 3, "max_steps": 25}' --set chunk_len=5 \
            --grid actor_lr=1e-3,3e-3 --grid critic_lr=1e-3,3e-3 ;;
    # the TD3 quickstart preset itself (fast_cn3.json = experiments.configs.quickstart_td3_config(): the
    # fast preset's CN N=3 instance, 160k env steps); static fields: one compiled program per
    # (critic_arch, shared_batch), the four one after another
    critic_layout) base=experiments/sweeps/fast_cn3.json run critic_layout \
            --grid critic_arch=per_agent,shared_trunk --grid shared_batch=false,true ;;
    *) echo "unknown sweep $n"; exit 2 ;;
  esac
done
