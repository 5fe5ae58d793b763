#!/usr/bin/env bash
# clean A/B of the arena limit on one device: TJ10 SARNet teacher preset, 1 seed, 2 epochs a segment, 4 segments
cd "$(dirname "$0")/../../.."
mkdir -p /tmp/mt
for rep in 1 2; do
  for arm in limit2 default; do
    d=/tmp/mt/ab2_${arm}_$rep; rm -rf $d
    n=$([ $arm = default ] && echo 0 || echo 2)
    SARNET_JAX_MALLOC_ARENAS=$n JAX_PLATFORMS=cpu PYTHONPATH=. python -m sarnet_jax train --preset tj_fast/tj10/sarnet-scaled-envs200-teacher \
      --set num_epochs=8 --set epochs_per_segment=2 --segments 4 --seeds 1 --no-eval --no-render --no-progress --checkpoint-every 100 --run-dir $d > $d.log 2>&1
  done
done
