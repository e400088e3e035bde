#!/usr/bin/env bash
# Fails if BINARY needs a glibc symbol version newer than MAX (e.g. 2.35 for JetPack 6).
#   cross/check-glibc.sh target-cross/aarch64-unknown-linux-gnu/release/cairn-onboard 2.35
set -euo pipefail
bin="$1" max="$2"
objdump=aarch64-linux-gnu-objdump
command -v "$objdump" >/dev/null || objdump=objdump
newer_than_max() { [ "$(printf '%s\n%s\n' "$1" "$max" | sort -V | tail -n 1)" != "$max" ]; }

# Lines look like `... (GLIBC_2.34) pthread_join`; keep "2.34 pthread_join".
symbols=$("$objdump" -T "$bin" | sed -n 's/.*(GLIBC_\([0-9.]*\)) *\(.*\)$/\1 \2/p')
newest=$(printf '%s\n' "$symbols" | cut -d' ' -f1 | sort -uV | tail -n 1)
if [ -z "$newest" ]; then
  echo "$(basename "$bin"): no glibc symbols (static?)"
  exit 0
fi
if newer_than_max "$newest"; then
  echo "$bin needs glibc $newest, newer than $max:" >&2
  printf '%s\n' "$symbols" | while read -r ver sym; do
    if newer_than_max "$ver"; then echo "  $sym (GLIBC_$ver)" >&2; fi
  done
  exit 1
fi
echo "$(basename "$bin"): newest glibc symbol $newest (limit $max)"
