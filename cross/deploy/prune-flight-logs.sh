#!/usr/bin/env bash
# Keeps /var/lib/cairn/flights under a size cap by deleting the oldest MCAP files first.
# Never deletes the newest file (the flight in progress). Run by cairn-prune-logs.timer.
#   prune-flight-logs.sh [DIR] [MAX_MIB]
set -euo pipefail
dir="${1:-/var/lib/cairn/flights}" max_mib="${2:-8192}"
[ -d "$dir" ] || exit 0
mapfile -t files < <(find "$dir" -maxdepth 1 -name '*.mcap' -printf '%T@ %p\n' | sort -n | cut -d' ' -f2-)
total=$(du -sm "$dir" | cut -f1)
i=0
while [ "$total" -gt "$max_mib" ] && [ $((i + 1)) -lt "${#files[@]}" ]; do
  echo "pruning ${files[$i]}"
  rm -f -- "${files[$i]}"
  i=$((i + 1))
  total=$(du -sm "$dir" | cut -f1)
done
