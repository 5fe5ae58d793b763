#!/usr/bin/env bash
# usage: probe_arms.sh [ARM ...] (default: all four, one after another); a 2-run TJ10 sweep, 10 epochs, one call,
# RSS every 10 s into /tmp/mt/p3_<arm>.rss. Arms: default (SARNET_JAX_MALLOC_ARENAS=0), limit2, trim (default
# arenas + malloc_trim every 10 s), dev1default (default arenas on one CPU device)
cd "$(dirname "$0")/../../.."
mkdir -p /tmp/mt
ARGS="sweep --algo reinforce --config experiments/sweeps/tj/tj10_sarnet_teacher.json --seeds 0,1 --metric eval/success --set imitation_coeff=16 --set num_epochs=10 --grid imitation_brake_weight=16"
arms=("$@"); [ ${#arms[@]} -eq 0 ] && arms=(default limit2 trim dev1default)
for arm in "${arms[@]}"; do
  out=/tmp/mt/p3_$arm; rm -rf $out
  case $arm in
    default) cmd="env SARNET_JAX_MALLOC_ARENAS=0 python -m sarnet_jax $ARGS --out $out";;
    limit2) cmd="env SARNET_JAX_MALLOC_ARENAS=2 python -m sarnet_jax $ARGS --out $out";;
    trim) cmd="env SARNET_JAX_MALLOC_ARENAS=0 python experiments/results/cpu_memory_growth/trimrun.py $ARGS --out $out";;
    dev1default) cmd="env SARNET_CPU_DEVICES=1 SARNET_JAX_MALLOC_ARENAS=0 python -m sarnet_jax $ARGS --out $out";;
    *) echo "unknown arm $arm" >&2; exit 2;;
  esac
  JAX_PLATFORMS=cpu PYTHONPATH=. $cmd > $out.log 2>&1 &
  pid=$!
  while kill -0 $pid 2>/dev/null; do echo "$(date +%H:%M:%S) $(ps -o rss= -p $pid)"; sleep 10; done > $out.rss
done
