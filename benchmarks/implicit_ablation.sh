#!/bin/bash
# Issue 30, docs/ablation.md G: toy single cascades with and without the implicit descriptor members,
# trained the same way and scored on validation v4 (python benchmarks/lowpoly_guard.py collect val4 ...).
#
#   bash benchmarks/implicit_ablation.sh 1   # round 1: 4 training meshes + 6 procedural parts, ~1 min a model
#   bash benchmarks/implicit_ablation.sh 2   # round 2: the 9 training meshes that are no validation object + 8 parts
#   bash benchmarks/implicit_ablation.sh 3   # round 3 (round 1's data): capacity and fewer members at reach 64 (E, F, H)
#   bash benchmarks/implicit_ablation.sh 4   # round 4 (round 1's data): 32 units with fewer members (I: sigma_r 0.2, inf; J: 0.4, inf)
#   bash benchmarks/implicit_ablation.sh 5   # round 5 (round 2's data, 10-15 minutes a model): A against I, the toy's best
#   bash benchmarks/implicit_ablation.sh 6   # round 6 (after 5): I as the CAD expert beside an organic expert of the same
#                                            # descriptor (round 5's organic meshes), a first-stage gate; shared and separate stages
#   bash benchmarks/implicit_ablation.sh 7   # round 7 (round 5's data): K, I's reach for the Gaussian chain alone (range
#                                            # filter to 16, Gaussian read off at 32 and 64: 80 passes a stage, I's 128)
#
# Run from the repository root with ../shared/data/train present and the "train" extra installed.
# Each descriptor names frame_axis "feature", the shipped default's: a descriptor dict without the key reads the
# legacy "smooth" (DescriptorConfig.from_dict), which the first toys of docs/ablation.md G used by mistake.
# Two jobs at a time, OMP_NUM_THREADS=1 each; models, logs and v4 rows under build/ablation-g/ROUND/.
# Then: python benchmarks/lowpoly_guard.py table build/ablation-g/1/v4_A0.json build/ablation-g/1/v4_B0.json

set -u
case "${1:-}" in
  -h|--help) sed -n '2,/^$/{s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
  1|2|3|4|5|6|7) ROUND=$1 ;;
  *) echo "implicit_ablation.sh: the round, 1 to 7 (--help for the usage)" >&2; exit 2 ;;
esac
cd "$(dirname "$0")/.."
OUT=build/ablation-g/$ROUND
mkdir -p "$OUT/clean"
DATA=../shared/data/train
if [ "$ROUND" != 2 ] && [ "$ROUND" != 5 ] && [ "$ROUND" != 6 ] && [ "$ROUND" != 7 ]; then
  MESHES="alligator cow spot twelve"
  TRAIN="--procedural 6 --procedural-faces 6000 --param max_epochs=30 --param max_faces_per_mesh=8000 --param max_samples_per_cluster=60000"
else  # not homer, cheburashka, angel, rabbit: synth.splits.VAL_OBJECTS
  MESHES="alligator beast beetle-alt cow iron nefertiti ogre spot twelve"
  TRAIN="--procedural 8 --procedural-faces 8000 --param max_epochs=40 --param max_faces_per_mesh=10000 --param max_samples_per_cluster=100000"
fi
for m in $MESHES; do ln -sf "$(realpath $DATA/$m.ply)" "$OUT/clean/$m.ply"; done
COMMON="$OUT/clean --noise correlated --levels 0.1 0.2 0.3 0.5 --seeds 0 1 $TRAIN --overwrite -q"
A='descriptor={"sigma_r":[0.2,0.4,"inf"],"checkpoints":[1,2,4,8,16],"frame_axis":"feature"}'
B='descriptor={"sigma_r":[0.2,0.4,"inf"],"checkpoints":[1,2,4,8,16],"frame_axis":"feature","implicit":[[0.4,128],["inf",512],["inf",2048]]}'
C='descriptor={"sigma_r":[0.2,0.4,"inf"],"checkpoints":[1,2,4,8,16],"frame_axis":"feature","implicit":[[0.4,128],[0.4,512]]}'
D='descriptor={"sigma_r":[0.2,0.4,"inf"],"checkpoints":[1,2,4,8,16,32,64],"frame_axis":"feature"}'
# round 3: D with 8 clusters (E), with 32 tanh units (F), and with one range sigma fewer (H: a third fewer passes)
H='descriptor={"sigma_r":[0.4,"inf"],"checkpoints":[1,2,4,8,16,32,64],"frame_axis":"feature"}'
I='descriptor={"sigma_r":[0.2,"inf"],"checkpoints":[1,2,4,8,16,32,64],"frame_axis":"feature"}'
I_DESC=$I
K='descriptor={"sigma_r":[0.2,"inf"],"checkpoints":[1,2,4,8,16],"gaussian_checkpoints":[32,64],"frame_axis":"feature"}'
job() {  # NAME SEED DESCRIPTOR [MORE --param ...]; with ONLY="C1 D1" in the environment, only those jobs run
  if [ -n "${ONLY:-}" ] && [[ " $ONLY " != *" $1 "* ]]; then return 0; fi
  local t0; t0=$(date +%s)
  OMP_NUM_THREADS=1 meshlab-rnn train $COMMON --seed "$2" -o "$OUT/$1.npz" --param "$3" "${@:4}" > "$OUT/$1.log" 2>&1
  echo "rc=$? train_s=$(( $(date +%s) - t0 ))" >> "$OUT/$1.log"
  OMP_NUM_THREADS=1 python benchmarks/lowpoly_guard.py collect val4 "$OUT/v4_$1.json" --model "$OUT/$1.npz" > "$OUT/v4_$1.log" 2>&1
  echo "rc=$? total_s=$(( $(date +%s) - t0 ))" >> "$OUT/v4_$1.log"
}
if [ "$ROUND" = 7 ]; then
  job K0 0 "$K" --param hidden=32 & job K1 1 "$K" --param hidden=32 & wait
  exit 0
fi
if [ "$ROUND" = 6 ]; then
  # the CAD expert is round 5's I (all nine meshes and the eight parts, as a routed fit's CAD specialist would be);
  # the organic expert learns from the seven organic ones alone (routing.geometric_label: not beetle-alt, twelve)
  for seed in ${SEEDS:-0 1}; do
    I=build/ablation-g/5/I$seed.npz
    [ -f "$I" ] || { echo "implicit_ablation.sh 6: run round 5 first ($I)" >&2; exit 1; }
    [ -f "$OUT/O$seed.npz" ] || OMP_NUM_THREADS=1 meshlab-rnn train "$OUT/clean" --exclude beetle-alt twelve --noise correlated \
      --levels 0.1 0.2 0.3 0.5 --seeds 0 1 --param max_epochs=40 --param max_faces_per_mesh=10000 \
      --param max_samples_per_cluster=100000 --overwrite -q --seed "$seed" -o "$OUT/O$seed.npz" --param "$I_DESC" \
      --param hidden=32 > "$OUT/O$seed.log" 2>&1 || exit 1
    OMP_NUM_THREADS=1 python benchmarks/validate_routed.py build "$OUT/R$seed.npz" --organic "$OUT/O$seed.npz" --cad "$I" \
      --organic-params '{}' --cad-params '{}' --levels 0.1 0.2 0.3 0.5 > "$OUT/R$seed.log" 2>&1 || exit 1
    OMP_NUM_THREADS=1 python benchmarks/validate_v3.py fit-gate "$OUT/G$seed.npz" --model "$OUT/R$seed.npz" --part train4 \
      --stage first --no-face-count --seed 0 > "$OUT/G$seed.log" 2>&1 || exit 1
    for kind in S P; do  # S: shared stages; P: separate, the same gate deciding (threshold 0: both run everywhere)
      OMP_NUM_THREADS=1 python benchmarks/validate_v3.py build "$OUT/$kind$seed.npz" --gate "$OUT/G$seed.npz" --threshold 0 \
        --model "$OUT/R$seed.npz" $([ $kind = S ] && echo --shared) > "$OUT/$kind$seed.log" 2>&1 || exit 1
      OMP_NUM_THREADS=1 python benchmarks/lowpoly_guard.py collect val4 "$OUT/v4_$kind$seed.json" --model "$OUT/$kind$seed.npz" \
        > "$OUT/v4_$kind$seed.log" 2>&1 &
    done
    wait
  done
  exit 0
fi
if [ "$ROUND" = 5 ]; then
  job A0 0 "$A" & job I0 0 "$I" --param hidden=32 & wait
  job A1 1 "$A" & job I1 1 "$I" --param hidden=32 & wait
  exit 0
fi
if [ "$ROUND" = 4 ]; then
  job I0 0 "$I" --param hidden=32 & job J0 0 "$H" --param hidden=32 & wait
  job I1 1 "$I" --param hidden=32 & job J1 1 "$H" --param hidden=32 & wait
  exit 0
fi
if [ "$ROUND" = 3 ]; then
  job E0 0 "$D" --param n_clusters=8 & job F0 0 "$D" --param hidden=32 & wait
  job H0 0 "$H" & job E1 1 "$D" --param n_clusters=8 & wait
  job F1 1 "$D" --param hidden=32 & job H1 1 "$H" & wait
  exit 0
fi
job A0 0 "$A" & job B0 0 "$B" & wait
job A1 1 "$A" & job B1 1 "$B" & wait
if [ "$ROUND" = 1 ]; then
  job C0 0 "$C" & job D0 0 "$D" & wait
  job C1 1 "$C" & job D1 1 "$D" & wait
fi
