#!/usr/bin/env bash
# The MAML ablations, end to end: every meta run of README's ablation table from one fixed-camera baseline, each
# scored at the same unseen cells (benchmarks/adaptation_sampled.py), then the paired summary
# (benchmarks/maml_ablations.py: JSON, PNG; `uv run python benchmarks/results_doc.py` puts it in the docs).
#
#     bash benchmarks/maml_ablations.sh [BASELINE_RUN]      # default runs/reproduce-unseen/baseline
#
# BASELINE_RUN: a finished fixed-camera train-baseline run (`mjxv reproduce --preset unseen` trains one; or
# `uv run mjxv train-baseline --preset cpu --out runs/cpu`). Run folders go to runs/ablations/ (relative to the
# repository), result files to benchmarks/results/adaptation_sampled_*.json. Resumable: a finished meta run or an
# existing result file is kept; delete it to measure it again. Cost on 2 cores (AMD EPYC, measured per piece):
# about 4 h; each K = 1 meta run about 9 min (K = 3: 17 min), each MAML-only scoring of the 24 cells about 9 min,
# the protocol run's scoring with every arm about 50 min.
#
# Sizes can shrink for a plumbing check (numbers then mean nothing): PRESET=smoke CAMERAS=1 SEEDS=1 EVAL=1
# STEPS=2 K3_STEPS=2 K3_LONG=4 LONG=4 OUT_DIR=runs/ablations-smoke RESULTS=runs/ablations-smoke/results.
set -euo pipefail
cd "$(dirname "$0")/.."

BASELINE=${1:-runs/reproduce-unseen/baseline}
PRESET=${PRESET:-cpu}           # the meta-train preset of the protocol run (K = 1, rate 10, 300 meta-steps)
CAMERAS=${CAMERAS:-8}           # unseen cameras of the box's test stream
SEEDS=${SEEDS:-3}               # seeds of the N = 5 new episodes
EVAL=${EVAL:-50}                # closed-loop episodes a cell
STEPS=${STEPS:-}                # meta-steps of the protocol run (default: the preset's, 300)
K3_STEPS=${K3_STEPS:-200}       # meta-steps of the K = 3 run (300 scored the same)
K3_LONG=${K3_LONG:-300}         # the K = 3 run continued, and the first-order K = 3 run
LONG=${LONG:-1000}              # the protocol run continued
OUT_DIR=${OUT_DIR:-runs/ablations}
RESULTS=${RESULTS:-benchmarks/results}

if [ ! -f "$BASELINE/config.json" ]; then
  echo "maml_ablations.sh: $BASELINE is not a train-baseline run folder (give a finished one as the argument)" >&2
  exit 2
fi
mkdir -p "$OUT_DIR" "$RESULTS"

meta() {  # meta NAME FLAGS...: a meta run over the camera box from the baseline, kept once finished
  local run="$OUT_DIR/$1"; shift
  if [ -f "$run/summary.json" ]; then return; fi
  local resume=()
  [ -f "$run/config.json" ] && resume=(--resume)
  uv run mjxv meta-train --baseline "$BASELINE" --preset "$PRESET" --protocol distribution --learn-inner-lr \
    ${STEPS:+--meta-steps "$STEPS"} --out "$run" "${resume[@]}" "$@" --no-progress
}

score() {  # score FILE META_RUN ARGS...: adaptation_sampled.py at the study's cells, kept once written
  local file="$RESULTS/adaptation_sampled_$1.json" run=$2; shift 2
  [ -f "$file" ] && return
  uv run python benchmarks/adaptation_sampled.py --meta "$run" --n-cameras "$CAMERAS" --outside 0 --canonical \
    --seeds "$SEEDS" --episodes 5 --steps-episodes 5 --eval-episodes "$EVAL" --out "$file" "$@"
}

# the protocol run (K = 1 at rate 10, rates learned at the shared outer rate) and every arm at its cells
meta protocol
score protocol "$OUT_DIR/protocol" --steps-grid 10 50 200
# one change each (the first column of README's ablation table)
meta rates --rates-lr 0.05
score rates "$OUT_DIR/rates" --arms maml --steps-grid 200
meta cameras5 --protocol sampled
score cameras5 "$OUT_DIR/cameras5" --arms maml --steps-grid 200
meta normalize --normalize
score normalize "$OUT_DIR/normalize" --arms maml --steps-grid 200
meta k1_lr333 --inner-lr 3.33 --rates-lr 0.05
score k1_lr333 "$OUT_DIR/k1_lr333" --arms maml --steps-grid 200
meta k3 --inner-steps 3 --inner-lr 3.33 --rates-lr 0.05 --meta-steps "$K3_STEPS"
score k3 "$OUT_DIR/k3" --arms maml finetune_k --steps-grid 200
meta k3_fo --inner-steps 3 --inner-lr 3.33 --rates-lr 0.05 --meta-steps "$K3_LONG" --first-order
score k3_fo "$OUT_DIR/k3_fo" --arms maml --steps-grid 200
# runs continued: the protocol run to 1000 meta-steps, K = 3 to 300 (copies, so the shorter ones stay scored)
for pair in "protocol meta1000 $LONG" "k3 k3_300 $K3_LONG"; do
  set -- $pair
  if [ ! -f "$OUT_DIR/$2/summary.json" ]; then
    [ -d "$OUT_DIR/$2" ] || cp -r "$OUT_DIR/$1" "$OUT_DIR/$2"
    uv run mjxv meta-train --baseline "$BASELINE" --config "$OUT_DIR/$2/config.json" --resume --out "$OUT_DIR/$2" \
      --meta-steps "$3" --no-progress
  fi
  score "$2" "$OUT_DIR/$2" --arms maml $([ "$2" = k3_300 ] && echo finetune_k) --steps-grid 200
done

files=()
for name in meta1000 rates cameras5 normalize k1_lr333 k3 k3_300 k3_fo; do files+=("$RESULTS/adaptation_sampled_$name.json"); done
uv run python benchmarks/maml_ablations.py --reference "$RESULTS/adaptation_sampled_protocol.json" --files "${files[@]}" \
  --randomized '' --out "$RESULTS/maml_ablations.json"
