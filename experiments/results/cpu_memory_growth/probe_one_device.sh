#!/usr/bin/env bash
cd "$(dirname "$0")/../../.."
ARGS="sweep --algo reinforce --config experiments/sweeps/tj/tj10_sarnet_teacher.json --seeds 0,1 --metric eval/success --set imitation_coeff=16 --set num_epochs=10 --grid imitation_brake_weight=16"
mkdir -p /tmp/mt
for arm in dev1default; do
  out=/tmp/mt/p3_$arm; rm -rf $out
  SARNET_CPU_DEVICES=1 SARNET_JAX_MALLOC_ARENAS=0 JAX_PLATFORMS=cpu PYTHONPATH=. python -m sarnet_jax $ARGS --out $out > $out.log 2>&1 &
  pid=$!
  while kill -0 $pid 2>/dev/null; do echo "$(date +%H:%M:%S) $(ps -o rss= -p $pid)"; sleep 10; done > $out.rss
done
