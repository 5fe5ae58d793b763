#!/usr/bin/env bash
# The sweeps behind the fast PPO preset (experiments.configs.FAST_PPO; the quickstart):
# SARNet, PPO, discrete cooperative navigation N = 3. Results land in
# experiments/results/sweeps/ppo_cn3/. Usage: bash experiments/sweeps/ppo_cn3.sh [NAME ...]
# Bases: ppo_cn3/base.json (the benchmark reward, 1.28M steps: gamma_lr);
# ppo_cn3/quickstart_anneal.json (quickstart_config() at 1.6M steps with the coverage term and
# lr_anneal_updates=250, the whole run: lr_anneal, entropy_clip); wallclock_*.json (the quickstart
# preset and its variants with other PPO epoch counts, each sized to the preset's wall clock).
set -euo pipefail
cd "$(dirname "$0")/../.."
export JAX_PLATFORMS=cpu
out=experiments/results/sweeps/ppo_cn3
base=experiments/sweeps/ppo_cn3/base.json
anneal=experiments/sweeps/ppo_cn3/quickstart_anneal.json
run() {  # name, base, extra args...
  local name=$1 base=$2; shift 2
  echo "== $name ($base): $*"
  /usr/bin/time -f "$name wall %e s" python -m sarnet_jax sweep --algo reinforce --config "$base" \
    --metric train/return --last 3 --out "$out/$name" "$@"
}
names=("$@"); [ ${#names[@]} -eq 0 ] && names=(gamma_lr)
for n in "${names[@]}"; do
  case $n in
    gamma_lr) run gamma_lr "$base" --seeds 1 --grid gamma=0.9,0.95,0.99 --grid learning_rate=3e-4,1e-3 ;;
    # learning_rate_final = learning_rate is a constant rate (the quickstart's at 1e-3)
    lr_anneal) run lr_anneal "$anneal" --seeds 1 --grid learning_rate=1e-3,2e-3,3e-3 --grid learning_rate_final=0,1e-3 ;;
    # at the lr_anneal sweep's choice (2e-3 annealed to 1e-3)
    entropy_clip) run entropy_clip "$anneal" --seeds 1 --set learning_rate=2e-3 --set learning_rate_final=1e-3 \
      --grid entropy_coeff=0.003,0.01,0.03 --grid clip_eps=0.2,0.3 ;;
    # equal wall clock (about 245 s of training per seed on 2 cores at the preset's 0.70 s per update):
    # fewer PPO epochs per batch (0.51 s with 3, 0.34 s with 2) buy more environment steps, more
    # (0.91 s with 6, at 4 or 2 minibatches) fewer;
    # one sweep per static variant, the preset itself (2.24M steps) as the baseline
    wallclock_base|wallclock_epochs2|wallclock_epochs3|wallclock_epochs6|wallclock_epochs6_mb2)
      run "$n" "experiments/sweeps/ppo_cn3/$n.json" --seeds 2 --grid learning_rate=2e-3 ;;
    *) echo "unknown sweep $n"; exit 2 ;;
  esac
done
