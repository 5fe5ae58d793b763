#!/usr/bin/env bash
# The traffic-junction sweeps (easy junction, 5 cars, CommNet, REINFORCE with
# batch-normalised advantages; tj10_teacher: TJ10 SARNet, Monte-Carlo control with
# the yielding rule's imitation term; tj10_brake_weight and tj10_teacher_mix: the
# same with the rule's brakes weighted, or with the rule driving some of the cars;
# tj10_commnet_*: TJ10 CommNet probes: a head layer, two passes, brake weight, pooling),
# run with the project's sweep tool; results land in experiments/results/sweeps/tj/. Usage: bash experiments/sweeps/tj.sh [NAME ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
export JAX_PLATFORMS=cpu
out=experiments/results/sweeps/tj
run() {  # name, base config, extra args...
  local name=$1 base=$2; shift 2
  echo "== $name: $*"
  /usr/bin/time -f "$name wall %e s" python -m sarnet_jax sweep --algo reinforce --config "$base" --seeds 1 \
    --metric train/success --last 3 --out "$out/$name" "$@"
}
commnet_probe() {  # name, brake weight[, CommNet kwargs as JSON[, more sweep args]]: a 1-seed probe of the TJ10 CommNet teacher preset
  local name=$1 weight=$2 kwargs=${3:-}
  shift $(( $# < 3 ? $# : 3 ))
  # (tj10_commnet_teacher.json: the tj_fast/tj10/commnet-scaled-envs200-teacher preset at 8M steps)
  run "$name" experiments/sweeps/tj/tj10_commnet_teacher.json \
    ${kwargs:+--set "model={\"name\": \"commnet\", \"kwargs\": $kwargs}"} \
    --grid imitation_brake_weight="$weight" --metric eval/success "$@"
}
names=("$@"); [ ${#names[@]} -eq 0 ] && names=(entropy_const gamma easy01_anneal)
for n in "${names[@]}"; do
  case $n in
    entropy_const) run entropy_const experiments/sweeps/tj/easy_commnet.json --grid entropy_coeff=0.08,0.12,0.16,0.24 ;;
    gamma) run gamma experiments/sweeps/tj/easy_commnet.json --set entropy_coeff=0.1 --grid gamma=0.5,0.75,0.9 ;;
    easy01_anneal) run easy01_anneal experiments/sweeps/tj/easy01_anneal.json \
                     --grid entropy_coeff=0.2,0.3 --grid mean_ratio=0.0,1.0 ;;
    # the tj_fast/tj10/sarnet-scaled-envs200-teacher preset at 8M steps with imitation_target="boltzmann"
    # (the trainer's default), ranked by the greedy evaluation (the later --metric wins)
    tj10_teacher) run tj10_teacher experiments/sweeps/tj/tj10_sarnet_teacher.json \
                    --grid imitation_coeff=1,4,16,64 --metric eval/success ;;
    # the same preset (weight 16) with the rule's brakes (about 3 % of the labels) weighted 4/16/36 against
    # GAS inside the imitation term; seeds 0-2, so each point is a 3-seed result
    tj10_brake_weight) run tj10_brake_weight experiments/sweeps/tj/tj10_sarnet_teacher.json \
                         --set imitation_coeff=16 --grid imitation_brake_weight=4,16,36 --metric eval/success \
                         --seeds 0,1,2 ;;
    # tj10_brake_weight needs about 13 GB (its process, whatever the plan's estimate says): beside a
    # second such sweep on a 24 GB machine it was OOM-killed after 101 min; this is the cut-down run
    tj10_brake16) run tj10_brake16 experiments/sweeps/tj/tj10_sarnet_teacher.json \
                    --set imitation_coeff=16 --grid imitation_brake_weight=16 --metric eval/success --seeds 0,1 ;;
    # the same preset (weight 16, brakes unweighted) with DAgger's β: the rule drives each car with
    # probability 0.5 at the start, annealed to 0 over 500 of the 1,000 updates; seeds 0-2
    tj10_teacher_mix) run tj10_teacher_mix experiments/sweeps/tj/tj10_sarnet_teacher.json \
                        --set imitation_coeff=16 --set teacher_mix_anneal_updates=500 \
                        --grid teacher_mix=0.5 --metric eval/success --seeds 0,1,2 ;;
    # CommNet does not fit the rule at the preset (linear head: imitation loss stalls at 0.22-0.26, and the
    # brake weight makes it over-brake): the preset (brakes weighted 16) with a 128-unit head layer,
    # TarMAC's TJ fix; seed 0, a 1-seed probe (add imitation_brake_weight values to the grid for more)
    tj10_commnet_head128) commnet_probe tj10_commnet_head128 16 '{"head_units": 128}' ;;
    # the same preset with a second communication pass per step (IC3Net's comm_passes): a follower can
    # then hear what the car ahead heard; seed 0
    tj10_commnet_rounds2) commnet_probe tj10_commnet_rounds2 16 '{"rounds": 2}' ;;
    # the same preset with the rule's brakes weighted 4 instead of 16 (CommNet over-brakes at 16); seed 0
    tj10_commnet_brake4) commnet_probe tj10_commnet_brake4 4 ;;
    # the same preset (brakes weighted 16) with the received hidden states summed, or max-pooled, instead
    # of averaged (CommNetConfig.pool, a deviation): a feature of one car is not diluted by the number
    # of others; seed 0
    tj10_commnet_sum) commnet_probe tj10_commnet_sum 16 '{"pool": "sum"}' ;;
    tj10_commnet_max) commnet_probe tj10_commnet_max 16 '{"pool": "max"}' ;;
    # the preset (brakes weighted 16) with Adam's learning rate 4e-3 instead of 1e-3 (TJ20 SARNet's fixed-rate
    # sweeps: the imitation loss falls faster): is CommNet's stalled imitation loss (0.22) an optimisation
    # limit? seed 0
    tj10_commnet_lr4e3) commnet_probe tj10_commnet_lr4e3 16 '' --set learning_rate=4e-3 ;;
    # TJ20 SARNet at the fast widths with the teacher (tj20_sarnet_w64_teacher.json: the
    # tj_fast/tj20/sarnet-scaled-envs100-teacher-w64 preset at 8M steps), the rule's brakes weighted 4
    # instead of 16: on TJ20 they are about 1.5 % of the labels (TJ10: 2.5-4 %); seed 0
    tj20_sarnet_w64_brake4) run tj20_sarnet_w64_brake4 experiments/sweeps/tj/tj20_sarnet_w64_teacher.json \
                              --grid imitation_brake_weight=4 --metric eval/success ;;
    # the same point on seeds 1 and 2 (seed 0 above): a 3-seed reading of weight 4 on TJ20
    tj20_sarnet_w64_brake4_s12) run tj20_sarnet_w64_brake4_s12 experiments/sweeps/tj/tj20_sarnet_w64_teacher.json \
                                  --grid imitation_brake_weight=4 --metric eval/success --seeds 1,2 ;;
    # the same base at the paper's fixed add rate 0.05 from the first update (no curriculum, the
    # tj_fast *-teacher-w64-fixed row's junction) with the brakes weighted 4; seeds 0-2 vmapped on one
    # device (one device: 3 seeds over the default 2 would pad a fourth run)
    tj20_sarnet_w64_fixed_brake4) XLA_FLAGS=--xla_force_host_platform_device_count=1 \
                                    run tj20_sarnet_w64_fixed_brake4 experiments/sweeps/tj/tj20_sarnet_w64_teacher.json \
                                    --set 'env_kwargs={"add_rate": 0.05, "route_onehot": true}' \
                                    --grid imitation_brake_weight=4 --metric eval/success --seeds 0,1,2 ;;
    # TJ10 SARNet (the tj10_brake16 base: widths 128, imitation weight 16) at the paper's fixed add rate
    # 0.2 from the first update, brakes weighted 4; seeds 0-2 vmapped on one device
    tj10_sarnet_fixed_brake4) XLA_FLAGS=--xla_force_host_platform_device_count=1 \
                                run tj10_sarnet_fixed_brake4 experiments/sweeps/tj/tj10_sarnet_teacher.json \
                                --set imitation_coeff=16 --set 'env_kwargs={"add_rate": 0.2, "route_onehot": true}' \
                                --grid imitation_brake_weight=4 --metric eval/success --seeds 0,1,2 ;;
    # the tj20_sarnet_w64_fixed_brake4 point (fixed rate 0.05, brakes weighted 4, seeds 0-2 on one device)
    # with Adam's learning rate ×2, ×4 or ×8: its imitation loss was still falling at 8M steps, and the
    # update is compute bound, so more movement per env step is the lever left for the TJ20 hour
    tj20_sarnet_w64_fixed_brake4_lr2e3|tj20_sarnet_w64_fixed_brake4_lr4e3|tj20_sarnet_w64_fixed_brake4_lr8e3)
      lr=${n##*_lr}; lr=${lr/e3/e-3}
      XLA_FLAGS=--xla_force_host_platform_device_count=1 \
        run "$n" experiments/sweeps/tj/tj20_sarnet_w64_teacher.json \
        --set 'env_kwargs={"add_rate": 0.05, "route_onehot": true}' --set imitation_brake_weight=4 \
        --grid learning_rate="$lr" --metric eval/success --seeds 0,1,2 ;;
    *) echo "unknown sweep $n"; exit 2 ;;
  esac
done
