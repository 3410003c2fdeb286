#!/usr/bin/env bash
# The Markov-expert study (docs/results.md, "A Markov expert"), as a resumable queue: each step is skipped once its
# output exists (the recorder and SFT resume by themselves). One long job at a time on the 2 cores.
#   bash experiments/markov_base.sh expert     # the expert on CALVIN's chains: D (1000), A, B, C (100 each)
#   bash experiments/markov_base.sh fit        # markov_fit on fresh D recordings (100 training, 20 held-out episodes)
#   bash experiments/markov_base.sh base       # recordings on A, B, C, SFT, evaluation on the 1000 chains of D
#   bash experiments/markov_base.sh dagger     # one DAgger round from that base, SFT, evaluation
#   bash experiments/markov_base.sh longer     # the base's SFT for 40k steps, evaluation
#   bash experiments/markov_base.sh seed1      # the base's SFT again with seed 1, evaluation
#   bash experiments/markov_base.sh dagger40k  # a DAgger round driven by the 40k-step base; from its checkpoint to
#                                              # 70k steps with and without the round's frames, on validation chains
#   bash experiments/markov_base.sh report NAME  # a run the validation chains chose, once on CALVIN's chains
#   bash experiments/markov_base.sh reportwording NAME  # the same chains with a training instruction (the gap)
#   bash experiments/markov_base.sh more       # 480 more ABC episodes (4x the frames); from the 40k checkpoint to
#                                              # 70k steps on all of them, against the 70k control, validation chains
#   bash experiments/markov_base.sh fitmore    # markov_fit on 80 and on 560 ABC episodes, scored held out and on its own
#                                              # frames
#   bash experiments/markov_base.sh mixing     # from the 560-episode run's 70k checkpoint, 30k more steps with
#                                              # layout mixing and without it, on validation chains
#   bash experiments/markov_base.sh layoutcode NAME...  # experiments/layout_code.py for each run, validation chains
#   bash experiments/markov_base.sh fast SEED [bottleneck]  # from scratch in one stretch: the 560 episodes, layout
#                                              # mixing from the first step, 45k steps with a cosine decay (<= 60 min),
#                                              # validation chains; bottleneck: with --task-bottleneck --task-loss 1 too
#   bash experiments/markov_base.sh staged SEED  # the committed base's three stretches (longer, more, mixing) again
#                                              # with SFT seed SEED, validation chains
#   bash experiments/markov_base.sh wording NAME  # the validation chains again with the training wording: the gap
#   bash experiments/markov_base.sh dd         # D->D: the one-stretch recipe (fast 0 bottleneck) on scene-D recordings
#   bash experiments/markov_base.sh rewording  # from the base's last checkpoint, 10k more steps: a rewording shift on
#                                              # the instruction, isotropic noise on it, neither; validation chains
#   bash experiments/markov_base.sh extend STEPS FROM  # the base's recipe continued from run FROM to STEPS steps
#   bash experiments/markov_base.sh bottleneck [SEED]  # from the committed base's weights, 10k steps decaying to
#                                               # the end: with the task bottleneck on the instruction and without
#                                               # it; validation chains, CALVIN's wording and the training wording
# Result files of the expert measured at an earlier commit are under results/markov_expert/v1/ (docs/results.md).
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

fit() {  # 100 + 20 fresh D episodes (the training half in two processes), three MLPs of 20k steps each
  $PY -m envs.demos --scenes D --episodes 50 --seed 100 --out $DATA/markov_d_fit_train $REC &
  $PY -m envs.demos --scenes D --episodes 50 --seed 102 --out $DATA/markov_d_fit_train_s1 $REC; wait
  $PY -m envs.demos --scenes D --episodes 20 --seed 101 --out $DATA/markov_d_fit_test $REC
  done_or $R/markov_fit_D.txt || $PY experiments/markov_fit.py --train $DATA/markov_d_fit_train \
    $DATA/markov_d_fit_train_s1 --test $DATA/markov_d_fit_test --steps 20000 > $R/markov_fit_D.txt
  cat $R/markov_fit_D.txt
}

SFT=(--backbone state --targets expert --standardize-actions --mask-padding --steps 12500 --threads ${THREADS:-2} --ema 0.999
     --no-progress --policy-kwargs '{"backbone_kwargs": {"egocentric": true, "film": true}}')
ONE_STRETCH=(--steps 45000 --layout-mixing --lr-schedule cosine)  # fast's schedule, also dd's
CLASSIFIER=(--task-bottleneck --task-loss 1)  # the instruction read through the task classifier

base() {  # ABC -> D: recordings on A, B, C with the Markov expert, SFT, evaluation on all 1000 chains of D
  $PY -m envs.demos --scenes A B C --episodes 80 --seed 0 --out $DATA/markov_abc $REC &
  $PY -m envs.demos --scenes A B C --episodes 80 --seed 1 --out $DATA/markov_abc_s1 $REC; wait
  [ -e $RUNS/sft/markov_abc/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 \
    --out $RUNS/sft/markov_abc "${SFT[@]}"
  done_or $R/eval_sft_markov_abc_D_1000.json || $PY evaluate.py --model $RUNS/sft/markov_abc/policy.pt --scene D \
    --n-chains 1000 --workers 2 --no-progress --json $R/eval_sft_markov_abc_D_1000.json
}

dagger() {  # one DAgger round from the base: the policy drives half the segments whole, the expert labels them
  $PY record.py --scenes A B C --episodes 60 --seed 21 --out $DATA/markov_abc_dagger --dagger \
    --perturb-policy $RUNS/sft/markov_abc/policy.pt --perturb-probability 0.5 $REC &
  $PY record.py --scenes A B C --episodes 60 --seed 22 --out $DATA/markov_abc_dagger_s1 --dagger \
    --perturb-policy $RUNS/sft/markov_abc/policy.pt --perturb-probability 0.5 $REC; wait
  [ -e $RUNS/sft/markov_abc_dagger/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc \
    $DATA/markov_abc_s1 $DATA/markov_abc_dagger $DATA/markov_abc_dagger_s1 --out $RUNS/sft/markov_abc_dagger "${SFT[@]}"
  done_or $R/eval_sft_markov_abc_dagger_D_1000.json || $PY evaluate.py --model $RUNS/sft/markov_abc_dagger/policy.pt \
    --scene D --n-chains 1000 --workers 2 --no-progress --json $R/eval_sft_markov_abc_dagger_D_1000.json
}

longer() {  # the base's recipe for 40k steps instead of 12.5k (its loss still fell at 12.5k)
  local run=$RUNS/sft/markov_abc_40k
  if [ ! -e $run/policy.pt ]; then
    # start from the base's checkpoint where there is one: SFT resumes bit-identically and the learning rate is
    # constant, so this is the 40k-step run of the same command (the measured run was made so)
    if [ ! -e $run/checkpoint.pt ] && [ -e $RUNS/sft/markov_abc/checkpoint.pt ]; then
      mkdir -p $run && cp -r $RUNS/sft/markov_abc/checkpoint.pt $RUNS/sft/markov_abc/tb $run/
    fi
    $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 --out $run "${SFT[@]}" --steps 40000
  fi
  done_or $R/eval_sft_markov_abc_40k_D_1000.json || $PY evaluate.py --model $run/policy.pt \
    --scene D --n-chains 1000 --workers 2 --no-progress --json $R/eval_sft_markov_abc_40k_D_1000.json
}

seed1() {  # the base's recipe with SFT seed 1 on the same recordings
  [ -e $RUNS/sft/markov_abc_s1/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 \
    --out $RUNS/sft/markov_abc_s1 --seed 1 "${SFT[@]}"
  done_or $R/eval_sft_markov_abc_seed1_D_1000.json || $PY evaluate.py --model $RUNS/sft/markov_abc_s1/policy.pt \
    --scene D --n-chains 1000 --workers 2 --no-progress --json $R/eval_sft_markov_abc_seed1_D_1000.json
}

resume_from() {  # resume_from RUN FROM: RUN starts from FROM's checkpoint (SFT resumes bit-identically)
  if [ ! -e $1/policy.pt ] && [ ! -e $1/checkpoint.pt ]; then mkdir -p $1 && cp -r $2/checkpoint.pt* $2/tb $1/; fi
}

validate() {  # validate RUN NAME [N]: N (200) validation chains of D (the training generator, seed 0), never CALVIN's
  local n=${3:-200}
  done_or $R/val_$2_D_$n.json || $PY evaluate.py --model $1/policy.pt --scene D --validation-seed 0 \
    --n-chains $n --workers 2 --no-progress --json $R/val_$2_D_$n.json
}

dagger40k() {  # the 40k-step base drives half the segments whole, the expert labels every frame it visits
  local base=$RUNS/sft/markov_abc_40k
  $PY record.py --scenes A B C --episodes 60 --seed 21 --out $DATA/markov_abc_dagger40k --dagger \
    --perturb-policy $base/policy.pt --perturb-probability 0.5 $REC &
  $PY record.py --scenes A B C --episodes 60 --seed 22 --out $DATA/markov_abc_dagger40k_s1 --dagger \
    --perturb-policy $base/policy.pt --perturb-probability 0.5 $REC; wait
  local run=$RUNS/sft/markov_abc_dagger40k_70k
  resume_from $run $base
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 \
    $DATA/markov_abc_dagger40k $DATA/markov_abc_dagger40k_s1 --out $run "${SFT[@]}" --steps 70000
  run=$RUNS/sft/markov_abc_70k  # the control: the same 30k steps on the base's own recordings
  resume_from $run $base
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 --out $run \
    "${SFT[@]}" --steps 70000
  validate $base sft_markov_abc_40k
  validate $RUNS/sft/markov_abc_dagger40k_70k sft_markov_abc_dagger40k_70k
  validate $RUNS/sft/markov_abc_70k sft_markov_abc_70k
}

report() {  # report NAME: the run the validation chains chose, once on CALVIN's 1000 chains
  done_or $R/eval_$1_D_1000.json || $PY evaluate.py --model $RUNS/sft/${1#sft_}/policy.pt --scene D \
    --n-chains 1000 --workers 2 --no-progress --json $R/eval_$1_D_1000.json
}

reportwording() {  # reportwording NAME: CALVIN's 1000 chains again, each subtask given its first training paraphrase
  done_or $R/eval_$1_D_1000_train_wording.json || $PY evaluate.py --model $RUNS/sft/${1#sft_}/policy.pt --scene D \
    --n-chains 1000 --instructions train --workers 2 --no-progress --json $R/eval_$1_D_1000_train_wording.json
}

more() {  # the fit overfits its 80 episodes (markov_fit: R^2 0.96 on them, 0.45 held out): 4x the episodes
  $PY -m envs.demos --scenes A B C --episodes 240 --seed 2 --out $DATA/markov_abc_s2 $REC &
  $PY -m envs.demos --scenes A B C --episodes 240 --seed 3 --out $DATA/markov_abc_s3 $REC; wait
  local run=$RUNS/sft/markov_abc_more_70k
  resume_from $run $RUNS/sft/markov_abc_40k
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 \
    $DATA/markov_abc_s3 --out $run "${SFT[@]}" --steps 70000
  validate $run sft_markov_abc_more_70k  # against the control, val_sft_markov_abc_70k_D_200.json
}

fitmore() {  # does the fit generalise better from more episodes? held out: the base's second recording, always
  for train in markov_abc "markov_abc markov_abc_s2 markov_abc_s3"; do
    local name=$(echo $train | tr ' ' '+')
    done_or $R/markov_fit_abc_$name.txt || $PY experiments/markov_fit.py --train $(printf "$DATA/%s " $train) \
      --test $DATA/markov_abc_s1 --steps 20000 --training-scores > $R/markov_fit_abc_$name.txt
    cat $R/markov_fit_abc_$name.txt
  done
}

mixing() {  # the layout as a scene code: vary the parts a task does not depend on (--layout-mixing)
  local demos="$DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 $DATA/markov_abc_s3"
  for variant in mixing plain; do
    local run=$RUNS/sft/markov_abc_more_100k_$variant
    resume_from $run $RUNS/sft/markov_abc_more_70k
    [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $demos --out $run "${SFT[@]}" --steps 100000 \
      $([ $variant = mixing ] && echo --layout-mixing)
    validate $run sft_markov_abc_more_100k_$variant
  done
}

layoutcode() {  # layoutcode NAME...: does the run read the scene off the layout? (experiments/layout_code.py)
  for name in "$@"; do
    local out=$R/layout_code_${name}_D_200.json
    done_or $out || $PY experiments/layout_code.py --model $RUNS/sft/${name#sft_}/policy.pt --scene D \
      --validation-seed 0 --n-chains 200 --workers 2 --no-progress --json $out
  done
}

fast() {  # fast SEED [bottleneck]: the base's data and layout mixing in one run from scratch that fits SFT's 60
  # minutes; the 100k-step base took three stretches and about 2 h 17 min. A constant rate had not converged at 70k
  # steps on these episodes, so the rate decays (cosine) to end the budget converged. bottleneck: the instruction
  # read through the task classifier from the first step (the committed base's last stretch adds it)
  case "${2:-}" in
    "") local extra=() ;;
    bottleneck) local extra=("${CLASSIFIER[@]}") ;;
    *) echo "fast: unknown variant $2 (bottleneck or none)" >&2; return 2 ;;
  esac
  local name=markov_abc_fast${2:+_$2}_s$1
  local run=$RUNS/sft/$name
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 \
    $DATA/markov_abc_s3 --out $run "${SFT[@]}" "${ONE_STRETCH[@]}" --seed $1 "${extra[@]}"
  validate $run sft_$name
  wording sft_$name
}

staged() {  # staged SEED: the committed base (SFT seed 0) made again with another seed, stretch by stretch as it was:
  # 40k steps on the first 160 episodes, then to 70k on all 560, then to 100k with --layout-mixing
  local first=$RUNS/sft/markov_abc_40k_s$1 second=$RUNS/sft/markov_abc_more_70k_s$1
  local third=$RUNS/sft/markov_abc_more_100k_mixing_s$1
  local all="$DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 $DATA/markov_abc_s3"
  [ -e $first/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_abc $DATA/markov_abc_s1 --out $first \
    "${SFT[@]}" --steps 40000 --seed $1
  resume_from $second $first
  [ -e $second/policy.pt ] || $PY train.py --algo sft --demos $all --out $second "${SFT[@]}" --steps 70000 --seed $1
  resume_from $third $second
  [ -e $third/policy.pt ] || $PY train.py --algo sft --demos $all --out $third "${SFT[@]}" --steps 100000 \
    --layout-mixing --seed $1
  validate $third sft_markov_abc_more_100k_mixing_s$1
}

wording() {  # wording NAME: the held-out wording's cost, the same validation chains with a training instruction
  local out=$R/val_$1_D_200_train_wording.json
  done_or $out || $PY evaluate.py --model $RUNS/sft/${1#sft_}/policy.pt --scene D --validation-seed 0 \
    --n-chains 200 --instructions train --workers 2 --no-progress --json $out
}

dd() {  # D->D: 160 scene-D episodes, the one-stretch recipe with the task classifier (fast SEED bottleneck: 45k
  # steps, cosine; layout mixing has nothing to vary in one scene's layout, kept so that the recipe is the same),
  # validation chains, both wordings; CALVIN's chains with `report sft_markov_d_fast_bottleneck_s0`
  $PY -m envs.demos --scenes D --episodes 80 --seed 10 --out $DATA/markov_d $REC &
  $PY -m envs.demos --scenes D --episodes 80 --seed 11 --out $DATA/markov_d_s1 $REC; wait
  local run=$RUNS/sft/markov_d_fast_bottleneck_s0
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $DATA/markov_d $DATA/markov_d_s1 --out $run "${SFT[@]}" \
    "${ONE_STRETCH[@]}" --seed 0 "${CLASSIFIER[@]}"
  validate $run sft_markov_d_fast_bottleneck_s0
  wording sft_markov_d_fast_bottleneck_s0
}

rewording() {  # the held-out wording costs the base a third of its score (wording sft_markov_abc_more_100k_mixing):
  # 10k more steps from its last checkpoint with the rewording shift (--lang-shift), with noise of the same size
  # (--lang-noise; both move an embedding about as far as a held-out instruction sits from its nearest paraphrase,
  # 0.41), and with neither (the control); the same validation chains, CALVIN's wording and the training wording
  local demos="$DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 $DATA/markov_abc_s3"
  for variant in shift noise control; do
    local run=$RUNS/sft/markov_abc_110k_$variant
    resume_from $run $RUNS/sft/markov_abc_more_100k_mixing
    local extra=()
    [ $variant = shift ] && extra=(--lang-shift 0.65)
    [ $variant = noise ] && extra=(--lang-noise 0.4)
    [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $demos --out $run "${SFT[@]}" --steps 110000 \
      --layout-mixing "${extra[@]}"
    validate $run sft_markov_abc_110k_$variant
  done
  for variant in shift noise control; do wording sft_markov_abc_110k_$variant; done
}

extend() {  # extend STEPS FROM: the base's last stretch (560 episodes, layout mixing, constant rate) continued from
  # run FROM's checkpoint to STEPS steps: 10k more steps lifted the base on the validation chains (rewording's control)
  local demos="$DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 $DATA/markov_abc_s3"
  local name=markov_abc_$(( $1 / 1000 ))k run=$RUNS/sft/markov_abc_$(( $1 / 1000 ))k
  resume_from $run $RUNS/sft/$2
  [ -e $run/policy.pt ] || $PY train.py --algo sft --demos $demos --out $run "${SFT[@]}" --steps $1 --layout-mixing
  validate $run sft_$name
}

bottleneck() {  # the wording costs the base 38 % (wording sft_markov_abc_more_100k_mixing): the instruction read
  # through a task classifier (--task-bottleneck, trained by its cross-entropy too), against the same 10k steps without
  # it. Both start from the 100k-step base's exported weights (mixing's run) with a fresh optimiser and a cosine
  # decay, so that the run ends at a small rate (checkpoints 10k apart at a constant rate spread 1.64-2.01:
  # extend). SEED (0 by default): the stretch's SFT seed (its batches and draws; the start weights are the same)
  local demos="$DATA/markov_abc $DATA/markov_abc_s1 $DATA/markov_abc_s2 $DATA/markov_abc_s3" seed=${1:-0}
  local suffix=$([ $seed = 0 ] || echo _s$seed)
  for variant in bottleneck control; do
    local name=markov_abc_init100k_$variant$suffix extra=()
    [ $variant = bottleneck ] && extra=("${CLASSIFIER[@]}")
    [ -e $RUNS/sft/$name/policy.pt ] || $PY train.py --algo sft --demos $demos --out $RUNS/sft/$name "${SFT[@]}" \
      --steps 10000 --layout-mixing --lr-schedule cosine --seed $seed \
      --init-from $RUNS/sft/markov_abc_more_100k_mixing/policy.pt "${extra[@]}"
    validate $RUNS/sft/$name sft_$name
    wording sft_$name
  done
}

"$@"
