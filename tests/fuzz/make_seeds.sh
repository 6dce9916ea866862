#!/usr/bin/env bash
# make_seeds.sh KIND DIR: writes seed inputs for one fuzz target into DIR (from the real
# recordings in tests/data and from generated messages).
set -euo pipefail
kind=$1 dir=$2
data="$(cd "$(dirname "$0")/../data" && pwd)"
mkdir -p "$dir"
# u16le length-prefixed parts, the format of tests/fuzz/fuzz_util.h SplitParts.
parts() {
  python3 - "$@" <<'PY'
import struct, sys
out = sys.stdout.buffer
for p in sys.argv[1:]:
    b = p.encode()
    out.write(struct.pack('<H', len(b)) + b)
PY
}
case "$kind" in
  pcd)
    head -c 3000 "$data/real/velodyne_pair/target.pcd" > "$dir/velodyne_head.pcd"
    head -c 3000 "$data/real/ouster_os1_128/scan_000000.pcd" > "$dir/ouster_head.pcd"
    printf 'VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3 4\n5 6 7 nan\n' > "$dir/ascii.pcd"
    ;;
  ply)
    head -c 2000 "$data/real/ouster_os1_128/map.ply" > "$dir/map_head.ply"
    printf 'ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n1 2 3 4\n5 6 7 8\n3 0 1 1\n' > "$dir/ascii.ply"
    ;;
  las)
    printf 'LASF' > "$dir/magic.las"
    ;;
  kitti)
    parts "$(head -c 64 /dev/zero | tr '\0' 'A')" "abcdabcd" "1 0 0 0 0 1 0 0 0 0 1 0
1 0 0 1 0 1 0 2 0 0 1 3" > "$dir/parts.bin"
    ;;
  session)
    parts '{"format":"mapkeep-session/1","robot":"r1","started_at":"2026-01-01T00:00:00Z","initial_guess":{"T_map_session":[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]},"sensor":{"beams":32}}' \
      "1 0 0 0 0 1 0 0 0 0 1 0" "0.0" "$(head -c 32 /dev/zero | tr '\0' 'B')" "abcdabcd" > "$dir/session.bin"
    ;;
  proto)
    parts MAPKEEP1 ping '{"client":"c1","seq":1}' > "$dir/ping.bin"
    parts MAPKEEP1 upload_chunk '{"client":"c1","seq":2,"upload_id":"u1","offset":0}' "payloadbytes" > "$dir/chunk.bin"
    parts MAPKEEP1 history '{"client":"c1","seq":3,"map":"site","bbox":[0,0,10,10]}' > "$dir/history.bin"
    ;;
  blob|place_db)
    printf '\0' > "$dir/empty.bin"
    ;;
  mcap)
    printf '\x89MCAP0\r\n' > "$dir/magic.mcap"
    ;;
  db3)
    printf 'SQLite format 3\0' > "$dir/magic.db3"
    ;;
  cdr)
    printf '\0\0\1\0\0' > "$dir/header.bin"
    ;;
  *) echo "make_seeds: unknown kind $kind" >&2; exit 2 ;;
esac
