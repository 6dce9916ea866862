#!/usr/bin/env bash
# Region-scoped jobs (issue 22): the same 32-beam session against the site map (1x) and the
# map tiled 16x (4 x 4 copies, the session touching one), in `mapkeep process` (prior = map
# file, prior = store version) and through mapkeepd (upload to a store holding the map). Wall
# time, CPU time and peak RSS from /usr/bin/time -v, per run. BENCHMARK.md "Region-scoped jobs".
#
#   tests/bench/daemon_bench_region.sh [WORK_DIR] [ROUNDS]
#
# Needs build/client/mapkeep, build/daemon/mapkeepd, build/tests/bench/storage_bench
# (scripts/setup -DMAPKEEP_BUILD_BENCH=ON). Rounds alternate 1x and 16x so that load changes on
# a shared machine hit both alike. Uses ports 17450/17451 (mapkeepd, loopback).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
W="${1:-/tmp/mapkeep-region-bench}"
ROUNDS="${2:-2}"
B="$ROOT/build/client/mapkeep"
D="$ROOT/build/daemon/mapkeepd"
SB="$ROOT/build/tests/bench/storage_bench"
mkdir -p "$W"
cd "$W"
[ -d site/epoch_01 ] || "$B" simulate --preset block --epochs 2 --scans 60 --beams 32 --out site -q
[ -f maps/map_16x.ply ] || "$SB" --region-maps site/epoch_00 maps --copies 16
for n in 1 16; do
  [ -d "store_$n" ] || "$B" --store "store_$n" import site "maps/map_${n}x.ply" >/dev/null
done

# one line per run: what, map, wall s, cpu s, peak RSS MB, extra
measure() {  # LOG -> "wall cpu rss_mb"
  awk -F': ' '/Elapsed/ {n=split($2,t,":"); w=0; for(i=1;i<=n;i++) w=w*60+t[i]}
              /User time/ {u=$2} /System time/ {s=$2}
              /Maximum resident/ {r=$2/1024}
              END {printf "%.1f %.1f %.0f", w, u+s, r}' "$1"
}

run_process() {  # KIND N ROUND
  local kind=$1 n=$2 r=$3 prior out="out_${1}_${2}_${3}"
  if [ "$kind" = file ]; then prior="maps/map_${n}x.ply"; else prior="store:site@1"; fi
  rm -rf "$out"
  /usr/bin/time -v "$B" --store "store_$n" process --prior "$prior" --session site/epoch_01 --out "$out" \
    >"$out.log" 2>&1
  echo "process-$kind ${n}x round $r: $(measure "$out.log") $(python3 -c '
import json, sys
j = json.load(open(sys.argv[1]))
print("prior in region", j["region"]["prior_points_in_region"], "of", j["region"]["prior_points_loaded"],
      "lifelong", j["points"]["lifelong"], "delta", j["points"]["delta"])' "$out/report.json")"
}

run_daemon() {  # N ROUND
  local n=$1 r=$2 s="dstore_${1}_${2}"
  rm -rf "$s"
  cp -r "store_$n" "$s"
  cat >"$s.json" <<EOF
{"store": "$W/$s", "backend": "store", "workers": 1,
 "endpoints": {"frontend": "tcp://127.0.0.1:17450", "events": "tcp://127.0.0.1:17451"},
 "pipeline": {"runner": "pipeline"}, "log": {"level": "warn"}}
EOF
  /usr/bin/time -v "$D" --config "$s.json" >"$s.log" 2>&1 &
  local tpid=$!
  sleep 1
  local t0 t1
  t0=$(date +%s.%N)
  MAPKEEP_CLIENT_NAME=bench "$B" --server tcp://127.0.0.1:17450 upload --map site site/epoch_01 --follow --json \
    >"$s.upload.json" 2>&1 || true
  t1=$(date +%s.%N)
  MAPKEEP_CLIENT_NAME=bench "$B" --server tcp://127.0.0.1:17450 jobs --json >"$s.jobs.json" 2>&1 || true
  kill -TERM "$(pgrep -P "$tpid" -x mapkeepd)" 2>/dev/null || true
  wait "$tpid" || true
  echo "mapkeepd ${n}x round $r: $(measure "$s.log") upload+job wall $(echo "$t1 - $t0" | bc) s $(python3 -c '
import json, sys
r = json.load(open(sys.argv[1]))["jobs"][0]["result"]
g = r["region"]
print("job", round(r["seconds"], 1), "s, tiles read", g["tiles_read"], "of", g["map_tiles"], "points read", g["points_read"],
      "of", g["map_points"], "lifelong", r["lifelong_points"], "delta", r["delta_points"], "tiles changed", r["tiles_changed"])' "$s.jobs.json")"
}

uptime
nproc; grep -m1 "model name" /proc/cpuinfo; free -g | head -2
for r in $(seq 1 "$ROUNDS"); do
  for n in 1 16; do run_process file "$n" "$r"; done
  for n in 1 16; do run_process store "$n" "$r"; done
  for n in 1 16; do run_daemon "$n" "$r"; done
done
for kind in file store; do
  for f in lifelong_map.pcd delta_map.pcd; do
    cmp -s "out_${kind}_1_1/$f" "out_${kind}_16_1/$f" && echo "process-$kind: $f 1x == 16x" || echo "process-$kind: $f 1x != 16x"
  done
done
uptime
