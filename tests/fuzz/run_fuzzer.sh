#!/usr/bin/env bash
# run_fuzzer.sh BINARY SEED_KIND SECONDS CORPUS_DIR
# Builds the seed corpus (make_seeds.sh, fuzz_seed_gen), runs the libFuzzer binary for SECONDS, and fails when
# it finds a crash, a leak, a timeout or an out-of-memory (the reproducer is left in
# CORPUS_DIR/../artifacts and its path printed). Regression inputs in tests/fuzz/regressions/
# are replayed first.
set -euo pipefail
bin=$1 kind=$2 seconds=$3 corpus=$4
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$corpus" "$corpus/../artifacts"
"$here/make_seeds.sh" "$kind" "$corpus"
# Valid files from mapkeep's encoders for the formats without a real recording (LAS, blobs, place db).
gen="$(dirname "$bin")/fuzz_seed_gen"
case "$kind" in las|blob|place_db) [ -x "$gen" ] && "$gen" "$kind" "$corpus" ;; esac
bag_gen="$(dirname "$bin")/fuzz_bag_seed_gen"
case "$kind" in mcap|db3|cdr) [ -x "$bag_gen" ] && "$bag_gen" "$kind" "$corpus" ;; esac
if [ -d "$here/regressions/$kind" ] && [ -n "$(ls -A "$here/regressions/$kind" 2>/dev/null)" ]; then
  "$bin" -runs=0 "$here/regressions/$kind"/*
fi
exec "$bin" -max_total_time="$seconds" -rss_limit_mb=3072 -timeout=20 -max_len=65536 \
  -print_final_stats=1 -artifact_prefix="$corpus/../artifacts/$(basename "$bin")-" "$corpus"
