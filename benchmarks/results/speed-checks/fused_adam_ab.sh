#!/bin/bash
# A/B of cbd_sac_continuous.py before and after fused Adam (see fused-adam-sac.md): two git
# worktrees, one process at a time, rounds in alternating order, --no-cbd (the change is the
# same in both modes), 3k steps with learning_starts 1k (2k updates), default env variables.
# usage: fused_adam_ab.sh BEFORE_TREE AFTER_TREE ROUNDS
set -u
before=$1 after=$2 rounds=$3
run() {  # tree label env
  out=$(mktemp -d)
  (cd "$1" && python cleanrl_cbd/cbd_sac_continuous.py --env-id "$3" --total-timesteps 3000 \
    --learning-starts 1000 --eval-episodes 0 --no-cbd --output-dir "$out" >/dev/null 2>&1)
  sps=$(grep -o '"charts/SPS": [0-9]*' "$out"/*/metrics.jsonl | tail -1 | grep -o '[0-9]*$')
  echo "$2 $3 $sps"
  rm -rf "$out"
}
for r in $(seq "$rounds"); do
  for env in HalfCheetah-v5 Humanoid-v5; do
    if (( r % 2 )); then run "$before" before "$env"; run "$after" after "$env"
    else run "$after" after "$env"; run "$before" before "$env"; fi
  done
done
