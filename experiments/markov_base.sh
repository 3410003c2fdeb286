#!/usr/bin/env bash
# The Markov-expert study (docs/results.md, "A Markov expert"), as a resumable queue: each step is skipped once its
# output exists (the recorder and SFT resume by themselves). One long job at a time on the 2 cores.
#   bash experiments/markov_base.sh expert     # the expert on CALVIN's chains: D (1000), A, B, C (100 each)
#   bash experiments/markov_base.sh fit        # markov_fit on fresh D recordings
#   bash experiments/markov_base.sh base       # recordings on A, B, C, SFT, one DAgger round, SFT
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
R=results/markov_expert
DATA=${DATA:-data}
RUNS=${RUNS:-runs}
REC="--expert markov --action-reference clamped --layout-obs --no-progress"
mkdir -p "$R"

done_or() { [ -e "$1" ] && echo "skip: $1 exists" && return 0; return 1; }

expert() {
  done_or $R/eval_markov_clamped_D_1000.json || $PY evaluate.py --policy expert --expert markov \
    --action-reference clamped --scene D --n-chains 1000 --workers 2 --no-progress --json $R/eval_markov_clamped_D_1000.json
  for scene in A B C; do
    done_or $R/eval_markov_clamped_${scene}_100.json || $PY evaluate.py --policy expert --expert markov \
      --action-reference clamped --scene $scene --n-chains 100 --workers 2 --no-progress \
      --json $R/eval_markov_clamped_${scene}_100.json
  done
  done_or $R/eval_markov_target_D_200.json || $PY evaluate.py --policy expert --expert markov \
    --action-reference target --scene D --n-chains 200 --workers 2 --no-progress --json $R/eval_markov_target_D_200.json
}

fit() {
  $PY -m envs.demos --scenes D --episodes 60 --seed 100 --out $DATA/markov_d_fit_train $REC &
  $PY -m envs.demos --scenes D --episodes 20 --seed 101 --out $DATA/markov_d_fit_test $REC; wait
  done_or $R/markov_fit_D.txt || $PY experiments/markov_fit.py --train $DATA/markov_d_fit_train \
    --test $DATA/markov_d_fit_test > $R/markov_fit_D.txt
  cat $R/markov_fit_D.txt
}

"$@"
