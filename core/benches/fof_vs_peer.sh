#!/usr/bin/env bash
# The FoF benchmark of the halo finder beside its scipy peer, on the same snapshot, in one go.
# Usage: core/benches/fof_vs_peer.sh SNAPSHOT PYTHON
#   SNAPSHOT: e.g. the z = 0 output of `ttt synth --grid 256 --box 84.55`
#   PYTHON:   a python with numpy and scipy (a throwaway virtualenv outside the repository)
set -euo pipefail
snapshot=$1
python=$2
here=$(cd "$(dirname "$0")" && pwd)
ttt=${TTT:-$here/../../target/release/ttt}
echo "== ttt bench (FoF three times, then FoF + unbinding of every group)"
/usr/bin/time -f "peak_rss_kb=%M wall_s=%e" "$ttt" bench "$snapshot" --repeat 3 --unbind
echo "== ttt bench, FoF only (peak memory of FoF without the catalogue)"
/usr/bin/time -f "peak_rss_kb=%M wall_s=%e" "$ttt" bench "$snapshot" --repeat 1
echo "== scipy peer"
/usr/bin/time -f "peak_rss_kb=%M wall_s=%e" "$python" "$here/fof_peer.py" "$snapshot"
