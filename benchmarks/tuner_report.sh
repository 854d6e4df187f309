#!/usr/bin/env bash
# Every tuner and reference in one evaluation (docs/history.md, "Every tuner and reference in one
# evaluation"), then across 8 drawn cells (docs/training.md, "Tuners across cells"). Not a test:
# ≈ 3.5 h on 2 cores from nothing (3 trainings ≈ 6–8 min each on the servo plant, the rule
# ≈ 7–15 min, 8 CMA-ES searches ≈ 45 min with exp2's 300 candidates, a fine-tuning ≈ 5 min, the
# evaluation ≈ 42 min, the one across cells ≈ 40 min). Every step whose output exists is skipped, so a stopped run resumes.
#
#   bash benchmarks/tuner_report.sh [OUT]          # default runs/tuner_report → OUT/eval/report.md
#   RAY=auto bash benchmarks/tuner_report.sh [OUT] # on a running Ray cluster (docs/training.md,
#                                                  # "Running on several machines"; OUT shared)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${1:-runs/tuner_report}
step() { echo "=== $(date +%T) $*"; }
# the executor of every parallel step: 2 local processes, or the Ray cluster at $RAY
if [ -n "${RAY:-}" ]; then EXEC=(--ray "$RAY"); else EXEC=(--jobs 2); fi

TRAIN=()                                 # the main job's training, three seeds
for s in 0 1 2; do
  [ -f "$OUT/train_s$s/ppo_1/best_model.zip" ] ||
    TRAIN+=(";;" $PY train/train.py --algo ppo --seed "$s" --log-folder "$OUT/train_s$s")
done
if [ ${#TRAIN[@]} -gt 0 ]; then
  step "train the seeds not trained yet"
  if [ -n "${RAY:-}" ]; then               # the seeds side by side, 2 CPUs each (2 envs)
    $PY -m agents.pools --ray "$RAY" --cpus 2 -- "${TRAIN[@]}"
  else
    for s in 0 1 2; do
      [ -f "$OUT/train_s$s/ppo_1/best_model.zip" ] ||
        $PY train/train.py --algo ppo --seed "$s" --log-folder "$OUT/train_s$s"
    done
  fi
fi
step rule
[ -f "$OUT/rule/rule.json" ] ||
  $PY train/optimize_rule.py --profiles 6 --test-profiles 4 --budget 60 --popsize 10 "${EXEC[@]}" \
    --features abs_kappa,abs_kappa_ahead,layer_height --no-progress --out "$OUT/rule"
SCHED=()
for pb in exp1=80 exp2=300 heldout:4=60 heldout:6=60 heldout:11=60 heldout:0=60 heldout:2=60 heldout:17=60; do
  p=${pb%=*} b=${pb#*=} o="$OUT/cma_${pb%=*}"; o=${o/:/_}
  step "cma $p ($b candidates)"
  [ -f "$o/schedule.json" ] ||
    $PY train/optimize_schedule.py --profile "$p" --knots 12 --free eps,kp --budget "$b" --popsize 10 \
      --seeds 2 --test-seeds 3 --start-grid 0.2,0.3,0.4,0.5,0.6 "${EXEC[@]}" --no-progress --out "$o"
  SCHED+=(--schedule "$o/schedule.json")
done
step "export seed 0 (the main job's), fine-tune it on exp2"
B="$OUT/train_s0/ppo_1" FT="$OUT/train_s0/ppo_1_ft_exp2"
[ -f "$B/export/schedule_exp1.json" ] || $PY train/export.py "$B" --profile exp1 --best --no-onnx
[ -f "$B/export/schedule_exp2.json" ] || $PY train/export.py "$B" --profile exp2 --best --no-onnx
[ -d "$FT" ] || $PY train/train.py --finetune "$B" --profile exp2
[ -f "$FT/export/schedule_exp2.json" ] || $PY train/export.py "$FT" --profile exp2 --best --no-onnx
step evaluate
[ -f "$OUT/eval/report.md" ] ||
  $PY train/evaluate.py --profiles exp1,exp2,heldout --eps 0,0.12,0.15 --grid 0:0.6:0.1 --select both \
    --rule "$OUT/rule/rule.json" "${SCHED[@]}" \
    --schedule "$B/export/schedule_exp1.json" --schedule "$B/export/schedule_exp2.json" \
    --schedule "$FT/export/schedule_exp2.json" \
    --model "$B" --model "$OUT/train_s1/ppo_1" --model "$OUT/train_s2/ppo_1" --model "$FT" \
    --load-best --seeds 3 --seed-offset 1000 "${EXEC[@]}" --no-progress --out "$OUT/eval"
step "evaluate across 8 drawn cells (issue 'Tuners that hold up')"
[ -f "$OUT/eval_cells/report.md" ] ||
  $PY train/evaluate.py --profiles exp1,exp2,heldout --eps 0 --grid 0:0.6:0.15 --kp-grid 0.7,1 \
    --cells 8 --plant servo --rule "$OUT/rule/rule.json" \
    --schedule "$B/export/schedule_exp1.json" --schedule "$B/export/schedule_exp2.json" \
    --model "$B" --model "$OUT/train_s1/ppo_1" --model "$OUT/train_s2/ppo_1" --model "$FT" \
    --load-best --seeds 3 --seed-offset 1000 "${EXEC[@]}" --no-progress --out "$OUT/eval_cells"
step "done: $OUT/eval/report.md, $OUT/eval_cells/report.md"
