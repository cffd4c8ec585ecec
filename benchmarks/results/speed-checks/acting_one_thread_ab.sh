#!/bin/bash
# A/B of acting on one torch thread (see acting-one-thread.md): two git worktrees, one process at
# a time, rounds in alternating order, default environment variables (torch's 2 threads).
#   dqn-cleanrl  cbd_dqn.py at CleanRL's DQN settings, CartPole-v1, 30k steps, --cbd and --no-cbd
#   dqn-defaults cbd_dqn.py at its own defaults, 30k of its 100k steps, --cbd
#   sac          cbd_sac_continuous.py, HalfCheetah-v5, 3k steps, learning_starts 1k, --no-cbd
# Prints: round config tree SPS wall_s
# usage: acting_one_thread_ab.sh BEFORE_TREE AFTER_TREE ROUNDS
set -u
before=$1 after=$2 rounds=$3
cleanrl="--total-timesteps 30000 --learning-starts 10000 --learning-rate 2.5e-4 --buffer-size 10000
  --batch-size 128 --hidden-sizes 120 84 --train-frequency 10 --gradient-steps 1
  --target-network-frequency 50 --start-e 1 --end-e 0.05 --exploration-fraction 0.5
  --eval-every 0 --eval-episodes 1"
declare -A configs=(
  [dqn-cleanrl-cbd]="cleanrl_cbd/cbd_dqn.py $cleanrl --cbd"
  [dqn-cleanrl-off]="cleanrl_cbd/cbd_dqn.py $cleanrl --no-cbd"
  [dqn-defaults-cbd]="cleanrl_cbd/cbd_dqn.py --total-timesteps 30000"
  [sac-off]="cleanrl_cbd/cbd_sac_continuous.py --env-id HalfCheetah-v5 --total-timesteps 3000
    --learning-starts 1000 --eval-episodes 0 --no-cbd"
)
run() {  # round tree label config
  out=$(mktemp -d)
  start=$(date +%s.%N)
  # shellcheck disable=SC2086
  (cd "$2" && python ${configs[$4]} --output-dir "$out" >/dev/null 2>&1)
  wall=$(echo "$(date +%s.%N) - $start" | bc)
  sps=$(grep -o '"charts/SPS": [0-9]*' "$out"/*/metrics.jsonl | tail -1 | grep -o '[0-9]*$')
  printf '%s %s %s %s %.1f\n' "$1" "$4" "$3" "$sps" "$wall"
  rm -rf "$out"
}
for r in $(seq "$rounds"); do
  for c in dqn-cleanrl-cbd dqn-cleanrl-off dqn-defaults-cbd sac-off; do
    if (( r % 2 )); then run "$r" "$before" before "$c"; run "$r" "$after" after "$c"
    else run "$r" "$after" after "$c"; run "$r" "$before" before "$c"; fi
  done
done
