#!/usr/bin/env bash
# Reproduces the models shipped in meshlab_rnn/models/ (see docs/models.md and docs/ablation.md).
# Run from the repository root with ../shared/data/train present and the "train" extra installed
# (pip install torch==2.13.0 && pip install -e ".[train]").
#
# `default` is a mixture of two specialist cascades, one for organic surfaces and one for CAD parts,
# with a learned per-face gate that blends their normals before one vertex update (issue 16;
# meshlab_rnn/mixture.py). The specialists train on the training part of validation split v2
# (benchmarks/validate_routed.py): the clean training meshes except the validation objects homer,
# cheburashka, angel and rabbit (the organic specialist only on those that are organic by their
# geometry: not twelve or beetle-alt), 12 procedural organic shapes (seed 500) and 24 procedural CAD
# shapes (seed 1234), plus for the CAD specialist 16 mechanical parts from the OpenCascade kernel
# (seed 1000) and for both virtual depth scans of their kind of object. The gate is fitted on the
# gate's training part of validation v4 (benchmarks/validate_v3.py --part train4; issue 23): split v3's,
# other objects and seeds than the specialists', plus the real Kinect cone's gate region, virtual scans
# through the sensor calibrated on that cone and spatially correlated noise. No benchmark mesh or
# object is used. The inference settings (final vertex
# update, light-noise stop) were chosen on validation (docs/ablation.md).
#
# `scan` (Kinect-like scan noise) is the earlier routed model without a gate, deprecated (default beats
# it on every validation group); `all` rebuilds both.
#
# `v2` (issue 30) is the second generation, two specialists that share their stages: one descriptor
# per stage whose 16-pass members are corrected on the faces' first coarse level (16 and 64 passes there: the
# reach of some 64-256 passes on the faces; docs/ablation.md G rounds 8-9), read by both specialists'
# regressors (32 tanh units), a first-stage gate that blends every stage, one cascade's filter work. They
# learn from the shipped specialists' data (white noise and virtual scans, here through randomised sensors
# around the calibrated Kinect; the CAD one also from the kernel's parts and the cone's training region),
# the gate from validation v4's training part (real, calibrated and correlated noise), as the default's.
# It is written to WORK_DIR/v2.npz and not shipped: docs/ablation.md G round 9 says why.
# V2_DATA, V2_CAD_DATA and V2_PARAMS override the specialists' data and parameters (the ablation's variants).
#
#   bash benchmarks/train_models.sh [default|scan|v2|all] [WORK_DIR] [MODEL_DIR]
#
# MODEL_DIR (default meshlab_rnn/models, the shipped files) is where the built models go;
# name another folder to time or check a rebuild without touching the shipped models.
#
# Resumable: every step's file has a stamp (WORK_DIR/steps) of its command, code and input files
# (benchmarks/steps.sh), so that a rerun after an interruption skips the steps that finished and redoes
# the rest; a step whose command, code or inputs changed runs again, and so every step after it.
# STEPS_FRESH=1 redoes every step.
set -euo pipefail
case ${1:-all} in
  -h|--help) sed -n '2,/^$/{s/^# \{0,1\}//;p}' "$0"; exit 0 ;;
  all|default|scan|v2) ;;
  *) echo "train_models.sh: unknown model '$1' (one of: default, scan, v2, all; --help for the usage)" >&2; exit 2 ;;
esac
cd "$(dirname "$0")/.."
which=${1:-all}
WORK=${2:-build/models}
MODELS=${3:-meshlab_rnn/models}
mkdir -p "$WORK" "$MODELS"
export STEP_STAMPS=${STEP_STAMPS:-$WORK/steps}  # the steps' stamps beside the work, never in the package
source benchmarks/steps.sh
# The two specialists train side by side: one thread each (BLAS, torch and the filters).
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
export MESHLAB_RNN_THREADS=${MESHLAB_RNN_THREADS:-1}
V=benchmarks/validate_routed.py
ORGANIC='{"descriptor": {"frame_axis": "taubin", "taubin": [1, 3, 6, 10]}}'
CAD='{"descriptor": {"frame_axis": "feature"}}'
ORGANIC_INFER='{"vertex_update": "solve", "fidelity": 0.01, "light_below": 22.0, "light_stages": 1, "light_fidelity": 0.1}'
CAD_INFER='{"vertex_update": "solve", "fidelity": 0.01}'
# scan noise: one stage, no light-noise stop (chosen on scan-noise validation, docs/ablation.md A.6)
# issue 16: the CAD specialist also learns from 16 kernel-made mechanical parts, both from virtual depth scans
ORGANIC_DATA="--scans"
CAD_DATA="--mechanical 16 --scans"
# issue 23 also trained both specialists on spatially correlated noise and calibrated virtual scans
# ("--scans --sensor kinect --correlated-levels 0.5 1.0", and "--cone" for the CAD one): on validation
# v4 they won the real-scan group but lost up to 0.9 deg on the white-noise groups, where the gate
# fitted on v4's training part alone won both ways (docs/ablation.md D). So the specialists stay as in
# issue 16, and the gate learns the real and correlated noise.
SCAN_ORGANIC_INFER='{"vertex_update": "solve", "fidelity": 0.01, "active_stages": 1}'

build() {  # name noise router_levels organic_infer organic_data cad_data gate(yes|no) levels...
  local name=$1 noise=$2 router=$3 organic_infer=$4 organic_data=$5 cad_data=$6 gate=$7; shift 7
  # a stale specialist from an earlier run is never built into the model: step removes an output whose
  # stamp does not match this command and code, trains, and checks that the file was written
  step "$WORK/${name}_organic.npz" python $V train "$WORK/${name}_organic.npz" organic --noise "$noise" --levels "$@" \
    --params "$ORGANIC" $organic_data &
  local organic_pid=$!
  step "$WORK/${name}_cad.npz" python $V train "$WORK/${name}_cad.npz" cad --noise "$noise" --levels "$@" \
    --params "$CAD" $cad_data &
  local cad_pid=$!
  local failed=0
  wait "$organic_pid" || { echo "train_models.sh: the organic specialist of $name failed" >&2; failed=1; }
  wait "$cad_pid" || { echo "train_models.sh: the CAD specialist of $name failed" >&2; failed=1; }
  ((failed == 0)) || exit 1
  local routed="$MODELS/${name}.npz"
  [[ $gate == yes ]] && routed="$WORK/${name}_routed.npz"
  step "$routed" python $V build "$routed" --organic "$WORK/${name}_organic.npz" --cad "$WORK/${name}_cad.npz" \
    --organic-params "$organic_infer" --cad-params "$CAD_INFER" --noise "$noise" --levels "$@" \
    ${router:+--router-levels $router} $cad_data
  if [[ $gate == yes ]]; then
    # the per-face gate that blends the two specialists: issue 23's, fitted on validation v4's training
    # part (v3's and issue 23's real Kinect cone (gate region), calibrated virtual scans and
    # correlated-noise cases) by the code of commit e2429b4. Issue 25's leak-free refit (held out by
    # object, without cow/spot/twelve) lost 0.38 deg on organic validation (docs/ablation.md F), so the
    # blend gate is fitted as before, from that commit's checkout (it caches its own specialist outputs).
    local old="$WORK/e2429b4"
    [[ -d $old ]] || git worktree add --detach "$old" e2429b4
    local gate_out routed_abs
    gate_out=$(realpath "$WORK/${name}_gate.npz") routed_abs=$(realpath "$routed")
    step "$gate_out" bash -c 'cd "$1" && PYTHONPATH="$1" python benchmarks/validate_v3.py fit-gate "$2" --model "$3" --part train4' \
      _ "$old" "$gate_out" "$routed_abs"
    # issue 24: a first-stage gate that decides which specialists' later stages run (leak-free, without
    # the face-count feature); weights <= 0.02 skip the CAD specialist's later stages, >= 0.98 the organic's
    step "$WORK/${name}_skip_gate.npz" python benchmarks/validate_v3.py fit-gate "$WORK/${name}_skip_gate.npz" \
      --model "$routed" --part train4 --stage first --no-face-count --seed 0
    step "$WORK/${name}_hybrid.npz" python benchmarks/validate_v3.py build "$WORK/${name}_hybrid.npz" \
      --gate "$WORK/${name}_gate.npz" --skip-gate "$WORK/${name}_skip_gate.npz" --threshold 0.02 --halo 3 --model "$routed"
    # issue 25: the scale-free edge weighting on sliver meshes and the self-check with its smoothed fallback;
    # issue 30 item 6: where the first-stage gate is sure, its 0 or 1 also on faces both specialists ran on
    # (sure="clip", decided again on validation v4 and the users' part: docs/ablation.md F)
    step "$MODELS/${name}.npz" python -c "import sys; from meshlab_rnn.models import load_model; \
from meshlab_rnn.routing import with_inference_params; m = with_inference_params(load_model(sys.argv[1]), edge_weight=1.0, \
edge_weight_above=0.1, self_check=0.6, fallback='smooth'); m.skip_gate.sure = 'clip'; m.save(sys.argv[2])" \
      "$WORK/${name}_hybrid.npz" "$MODELS/${name}.npz"
  fi
}

# issue 30: the descriptor both v2 specialists read (docs/ablation.md G), their width, and their data
# (round 8: the organic specialist's Taubin members in the shared descriptor won 0.16 deg on v4's mean; round 9:
# the reach of 64 explicit passes replaced by coarse corrections of the 16-pass members, cheaper and as good)
V2_PARAMS=${V2_PARAMS:-'{"descriptor": {"frame_axis": "feature", "sigma_r": [0.2, "inf"], "checkpoints": [1, 2, 4, 8, 16], "taubin": [1, 3, 6, 10], "coarse": [[1, 0.2, 16], [1, "inf", 16], [1, 0.2, 64], [1, "inf", 64]]}, "hidden": 32}'}
# issue 30 round 8 (docs/ablation.md G): correlated training noise cost the white-noise groups 0.3-4.5 deg on
# validation v4 and bought the correlated group nothing (the reach does that), so the specialists learn the
# shipped ones' data (white noise and virtual scans) and the gate the real and correlated noise, as the default's;
# round 9: their virtual scans through randomised sensors around the calibrated Kinect, and the CAD specialist
# the cone's own training region, won the calibrated scans of held-out kernel parts (part "kernel") and the real region
V2_DATA=${V2_DATA:-"--scans --sensor kinect"}
V2_CAD_DATA=${V2_CAD_DATA:-"--cone"}  # the CAD specialist's own extra data
V2_LEVELS="0.1 0.2 0.3 0.5 0.7"

build_v2() {
  step "$WORK/v2_organic.npz" python $V train "$WORK/v2_organic.npz" organic --noise gaussian --levels $V2_LEVELS \
    --params "$V2_PARAMS" $V2_DATA &
  local organic_pid=$!
  step "$WORK/v2_cad.npz" python $V train "$WORK/v2_cad.npz" cad --noise gaussian --levels $V2_LEVELS \
    --params "$V2_PARAMS" $V2_DATA $V2_CAD_DATA --mechanical 16 &
  local cad_pid=$!
  local failed=0
  wait "$organic_pid" || { echo "train_models.sh: the v2 organic specialist failed" >&2; failed=1; }
  wait "$cad_pid" || { echo "train_models.sh: the v2 CAD specialist failed" >&2; failed=1; }
  ((failed == 0)) || exit 1
  # the specialists' inference settings are the default's (its organic one's light-noise stop included)
  step "$WORK/v2_routed.npz" python $V build "$WORK/v2_routed.npz" --organic "$WORK/v2_organic.npz" \
    --cad "$WORK/v2_cad.npz" --organic-params "$ORGANIC_INFER" --cad-params "$CAD_INFER" --noise gaussian \
    --levels $V2_LEVELS $CAD_DATA
  # the first-stage gate, as the default's skip gate (leak-free, no face count), on the v2 specialists' first stages
  step "$WORK/v2_gate.npz" python benchmarks/validate_v3.py fit-gate "$WORK/v2_gate.npz" --model "$WORK/v2_routed.npz" \
    --part train4 --stage first --no-face-count --seed 0
  step "$WORK/v2_shared.npz" python benchmarks/validate_v3.py build "$WORK/v2_shared.npz" --gate "$WORK/v2_gate.npz" \
    --threshold 0 --model "$WORK/v2_routed.npz" --shared
  # the default's final-update settings (edge weighting on sliver meshes, the self-check and its smoothed fallback)
  step "$WORK/v2.npz" python -c "import sys; from meshlab_rnn.models import load_any; \
from meshlab_rnn.routing import with_inference_params; m = with_inference_params(load_any(sys.argv[1]), edge_weight=1.0, \
edge_weight_above=0.1, self_check=0.6, fallback='smooth'); m.save(sys.argv[2])" "$WORK/v2_shared.npz" "$WORK/v2.npz"
}

if [[ $which == v2 ]]; then
  build_v2
fi
if [[ $which == all || $which == default ]]; then
  # the router (whose features feed the gate) learns from the specialists' own noise levels: the earlier
  # extra levels 0.9 and 1.1 had been chosen after a benchmark result (issue 16), so they are gone
  build default gaussian "" "$ORGANIC_INFER" "$ORGANIC_DATA" "$CAD_DATA" yes 0.1 0.2 0.3 0.5 0.7
fi
if [[ $which == all || $which == scan ]]; then
  build scan scan "" "$SCAN_ORGANIC_INFER" "" "" no 0.2 0.4 0.6 0.8 1.0
fi
