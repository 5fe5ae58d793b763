#!/usr/bin/env bash
# usage: memprobe.sh NAME [ENV=VAL ...]; a 2-run TJ10 teacher sweep of 20 epochs (200 updates), RSS every 10 s
name=$1; shift
cd "$(dirname "$0")/../../.."
env "$@" JAX_PLATFORMS=cpu python -m sarnet_jax sweep --algo reinforce --config experiments/sweeps/tj/tj10_sarnet_teacher.json \
  --seeds 0,1 --metric eval/success --out /tmp/memprobe_$name --set imitation_coeff=16 --set num_epochs=20 \
  --grid imitation_brake_weight=16 > /tmp/memprobe_$name.log 2>&1 &
pid=$!
while kill -0 $pid 2>/dev/null; do
  echo "$(date +%H:%M:%S) $(ps -o rss= -p $pid)"; sleep 10  # env execs python: $pid is the run
done > /tmp/memprobe_$name.rss
