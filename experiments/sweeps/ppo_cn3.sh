#!/usr/bin/env bash
# The sweeps behind the fast PPO preset (experiments.configs.FAST_PPO; the quickstart):
# SARNet, PPO, discrete cooperative navigation N = 3 on the benchmark reward. Results land in
# experiments/results/sweeps/ppo_cn3/. Usage: bash experiments/sweeps/ppo_cn3.sh [NAME ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
export JAX_PLATFORMS=cpu
out=experiments/results/sweeps/ppo_cn3
base=experiments/sweeps/ppo_cn3/base.json
run() {  # name, extra args...
  local name=$1; shift
  echo "== $name: $*"
  /usr/bin/time -f "$name wall %e s" python -m sarnet_jax sweep --algo reinforce --config "$base" \
    --metric train/return --last 3 --out "$out/$name" "$@"
}
names=("$@"); [ ${#names[@]} -eq 0 ] && names=(gamma_lr)
for n in "${names[@]}"; do
  case $n in
    gamma_lr) run gamma_lr --seeds 1 --grid gamma=0.9,0.95,0.99 --grid learning_rate=3e-4,1e-3 ;;
    *) echo "unknown sweep $n"; exit 2 ;;
  esac
done
