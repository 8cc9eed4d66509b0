# Resumable steps for the training recipes (sourced by benchmarks/train_models.sh; issue 30 item 5).
#
#   step OUT CMD...   run CMD, which writes the file OUT, unless an earlier run already did with the
#                     same command on the same code: OUT exists beside its stamp OUT.step, which holds
#                     the command and the commit (with "-dirty" for a changed working tree). A step
#                     that fails, or is killed, leaves no stamp, so a rerun of the recipe redoes it
#                     and skips everything that finished. STEPS_FRESH=1 in the environment redoes all.
#
# Run from the repository root, sourced: `source benchmarks/steps.sh` (run as a script, it prints this).

step_code() {  # the code a step ran on: the commit, "-dirty" when the working tree differs
  git describe --always --dirty --abbrev=12 2>/dev/null || echo "no-git"
}

step() {
  local out=$1; shift
  local stamp="$out.step" want
  want="$(printf '%q ' "$@")@ $(step_code)"
  if [[ -z ${STEPS_FRESH:-} && -f $out && -f $stamp && $(<"$stamp") == "$want" ]]; then
    echo "step: $out is done (same command, same code): skipped" >&2
    return 0
  fi
  rm -f "$out" "$stamp"  # a stale output must never stand in for this step's
  "$@" || return $?
  if [[ ! -f $out ]]; then
    echo "step: the command did not write $out" >&2
    return 1
  fi
  printf '%s' "$want" > "$stamp"
}

if [[ ${BASH_SOURCE[0]} == "$0" ]]; then  # run rather than sourced: the usage, and nothing else
  sed -n '1,/^$/{s/^# \{0,1\}//;p}' "$0"
  exit 0
fi
