#!/usr/bin/env bash
# The fuzzing campaign (security issue #18, "Fuzzing at depth"): every cargo-fuzz target of
# the repository, one after the other, each for RUNS executions (default 1,000,000) from its
# checked-in seeds, then a table of the figures (README "Fuzzing").
#
#   fuzz/campaign.sh                  # everything, 1,000,000 executions per target
#   RUNS=10000 fuzz/campaign.sh map   # some targets only (names as in the table), fewer runs
#
# Needs nightly and cargo-fuzz 0.13.2 (`cargo install cargo-fuzz --locked --version 0.13.2`).
# One fuzzer at a time (-workers=1 -jobs=1). Each crate's fuzz/ is its own workspace with its
# own target dir; FUZZ_TARGET_DIR=<dir> makes them share one (fewer dependency rebuilds), and
# with FUZZ_PREBUILT=1 the binaries built there (`cargo +nightly fuzz build --target-dir <dir>`
# in each crate) are run directly, so runs can overlap the next crate's build.
# The corpus grows in <crate>/fuzz/corpus/<target> (git-ignored; the seeds stay as checked
# in), crashes land in <crate>/fuzz/artifacts/<target>, logs in fuzz-out/.
set -uo pipefail
cd "$(dirname "$0")/.."
root=$PWD
runs=${RUNS:-1000000}
out=$root/fuzz-out
mkdir -p "$out"

# crate dir : target
all=(
  proto:decode proto:topic
  hil_sim:mavlink
  knowledge_base:map knowledge_base:mission knowledge_base:scenario
  onboard:onboard_config
  gcs:gcs_config gcs:repair gcs:grammar
)
want=("$@")
selected() {
  [ ${#want[@]} -eq 0 ] && return 0
  local w
  for w in "${want[@]}"; do [ "$w" = "$1" ] && return 0; done
  return 1
}

rows=()
status=0
for entry in "${all[@]}"; do
  dir=${entry%%:*}
  t=${entry#*:}
  selected "$t" || continue
  seeds=$dir/fuzz/seeds/$t
  # proto's seeds predate the per-target layout: decode reads fuzz/seeds, topic none.
  if [ "$dir" = proto ]; then
    if [ "$t" = decode ]; then seeds=proto/fuzz/seeds; else seeds=""; fi
  fi
  corpus=$dir/fuzz/corpus/$t
  mkdir -p "$corpus"
  nseeds=0
  [ -n "$seeds" ] && nseeds=$(find "$seeds" -maxdepth 1 -type f | wc -l)
  crashes_before=$(find "$dir/fuzz/artifacts/$t" -type f 2>/dev/null | wc -l)
  td=()
  [ -n "${FUZZ_TARGET_DIR:-}" ] && td=(--target-dir "$FUZZ_TARGET_DIR")
  log=$out/$t.log
  echo "=== $t: $runs executions ($dir/fuzz, $nseeds seeds) -> $log"
  start=$(date +%s)
  rm -f "$dir"/fuzz-0.log "$dir"/fuzz/fuzz-0.log
  flags=(-runs="$runs" -workers=1 -jobs=1 -rss_limit_mb=2048 -print_final_stats=1)
  bin=${FUZZ_TARGET_DIR:-}/x86_64-unknown-linux-gnu/release/$t
  if [ "${FUZZ_PREBUILT:-0}" = 1 ] && [ -n "${FUZZ_TARGET_DIR:-}" ] && [ -x "$bin" ]; then
    # Built already (`cargo fuzz build --target-dir`): run the binary itself, so another
    # crate's build holding the target dir's lock does not stall this run; in a directory of
    # its own (libFuzzer's job log), so campaigns of different targets can run side by side.
    mkdir -p "$dir/fuzz/artifacts/$t" "$out/$t.d"
    rm -f "$out/$t.d/fuzz-0.log"
    (cd "$out/$t.d" && "$bin" "$root/$corpus" ${seeds:+"$root/$seeds"} "${flags[@]}" \
        -artifact_prefix="$root/$dir/fuzz/artifacts/$t/") >"$log" 2>&1
  else
    (cd "$dir" && cargo +nightly fuzz run "${td[@]}" "$t" "fuzz/corpus/$t" ${seeds:+"$root/$seeds"} -- \
        "${flags[@]}") >"$log" 2>&1
  fi
  rc=$?
  # With -jobs, libFuzzer runs the fuzzer in a child process that logs to fuzz-0.log.
  for j in "$dir"/fuzz-0.log "$dir"/fuzz/fuzz-0.log "$out/$t.d/fuzz-0.log"; do
    [ -f "$j" ] && cat "$j" >>"$log" && rm -f "$j"
  done
  wall=$(( $(date +%s) - start ))
  last=$(grep -E '^#[0-9]+' "$log" | tail -1)
  execs=$(grep -m1 '^stat::number_of_executed_units' "$log" | awk '{print $2}')
  eps=$(grep -m1 '^stat::average_exec_per_sec' "$log" | awk '{print $2}')
  cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$last")
  ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$last")
  crashes=$(( $(find "$dir/fuzz/artifacts/$t" -type f 2>/dev/null | wc -l) - crashes_before ))
  [ "$rc" -ne 0 ] && status=1
  rows+=("| \`$t\` | $dir/fuzz | $nseeds | ${execs:-?} | ${cov:-?} | ${ft:-?} | $crashes | ${wall} s (${eps:-?}/s) | $rc |")
  tail -3 "$log"
done

echo
echo "| target | crate | seeds | execs | cov | ft | new crashes | wall (exec/s) | exit |"
echo "|---|---|---|---|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
exit $status
