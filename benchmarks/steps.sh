# Resumable steps for the training recipes (sourced by benchmarks/train_models.sh; issue 30 item 5).
#
#   step OUT CMD...   run CMD, which writes the file OUT, unless an earlier run already did with the
#                     same command on the same code and the same inputs. The stamp (in STEP_STAMPS,
#                     default build/steps) holds the command, the commit with a hash of the working
#                     tree's changes to the code (the shipped model files left out: the recipe writes
#                     them), and the sha256 of every file the command names (the steps before it:
#                     an upstream step that ran again changes them, so every step after it runs again).
#                     A step that fails, or is killed, leaves no stamp, so a rerun of the recipe redoes
#                     it and skips everything that finished. STEPS_FRESH=1 in the environment redoes all.
#
# Run from the repository root, sourced: `source benchmarks/steps.sh` (run as a script, it prints this).

step_code() {  # the code a step ran on: the commit, and a hash of the uncommitted changes to the code
  local head diff
  head=$(git rev-parse --short=12 HEAD 2>/dev/null) || { echo "no-git"; return 0; }
  diff=$(git diff HEAD -- meshlab_rnn benchmarks ':!meshlab_rnn/models/*.npz' 2>/dev/null | sha256sum | cut -c1-12)
  echo "$head+$diff"
}

step_inputs() {  # OUT ARGS...: the sha256 of every existing file among ARGS but OUT
  local out=$1 arg; shift
  for arg in "$@"; do
    if [[ $arg != "$out" && -f $arg ]]; then
      printf '%s=%s ' "$arg" "$(sha256sum "$arg" | cut -c1-16)"
    fi
  done
}

step() {
  local out=$1; shift
  local dir=${STEP_STAMPS:-build/steps} want
  mkdir -p "$dir"
  local stamp="$dir/$(printf '%s' "$out" | tr '/' '_').step"
  want="$(printf '%q ' "$@")@ $(step_code) < $(step_inputs "$out" "$@")"
  if [[ -z ${STEPS_FRESH:-} && -f $out && -f $stamp && $(<"$stamp") == "$want" ]]; then
    echo "step: $out is done (same command, code and inputs): skipped" >&2
    return 0
  fi
  rm -f "$stamp"
  local before=""
  if [[ $out == meshlab_rnn/models/* ]]; then  # a shipped model stays until its new file replaces it (atomically)
    before=$(stat -c '%i %Y %s' "$out" 2>/dev/null || true)
  else
    rm -f "$out"  # a stale output must never stand in for this step's
  fi
  "$@" || return $?
  if [[ ! -f $out || ( -n $before && $(stat -c '%i %Y %s' "$out") == "$before" ) ]]; then
    echo "step: the command did not write $out" >&2
    return 1
  fi
  printf '%s' "$want" > "$stamp"
}

if [[ ${BASH_SOURCE[0]} == "$0" ]]; then  # run rather than sourced: the usage, and nothing else
  sed -n '1,/^$/{s/^# \{0,1\}//;p}' "$0"
  exit 0
fi
