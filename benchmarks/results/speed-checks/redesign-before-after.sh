#!/usr/bin/env bash
# Interleaved before/after speed check: two rounds each, one process at a time.
set -u
: "${BEFORE:?worktree of f2b0808}" "${AFTER:?worktree of d431cad}" "${OUT:?folder for the reports}"
ONLY=dqn-cleanrl,sac-HalfCheetah-v5,ppo-Breakout
for round in 1 2; do
  for side in before after; do
    if [ $side = before ]; then dir=$BEFORE; else dir=$AFTER; fi
    (cd $dir && PYTHONPATH=$dir python -m benchmarks.speed --only $ONLY --no-anchors --repeats 1 \
       --out $OUT/$side-$round.md) > $OUT/$side-$round.log 2>&1
    echo "$side $round rc=$?" >> $OUT/progress
  done
done
echo done >> $OUT/progress
