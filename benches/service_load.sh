#!/usr/bin/env bash
# Latency of the result routes under 50 concurrent clients, and the service's overhead over
# `ttt analyze` on the same run. Needs `wrk` (Debian package `wrk`) and a release build:
#
#   cargo build --release && benches/service_load.sh [GRID]
#
# Makes a GRID³ universe (default 64) with `ttt synth`, serves it on 127.0.0.1, uploads it,
# runs one job, then loads `/tables/amplitude` and a 50-halo page of `/haloes` with 50
# connections for 10 s each, first idle and then while a second job runs.
set -euo pipefail
cd "$(dirname "$0")/.."
grid=${1:-64}
ttt=$PWD/target/release/ttt
work=$(mktemp -d)
trap 'kill "$server" 2>/dev/null || true; rm -rf "$work"' EXIT
command -v wrk >/dev/null || { echo "wrk is not installed" >&2; exit 1; }

"$ttt" synth --grid "$grid" --outputs 50,1,0 --max-dlna 0.1 --dir "$work/universe" >/dev/null
spec='{"haloes": {"min_particles": 20}, "snapshots": {"ic": "z50", "select": "z0"}}'
echo "$spec" >"$work/spec.json"
args=()
labels=(z50 z1 z0)
for i in 0 1 2; do args+=(--snapshot "${labels[$i]}=$work/universe/snapshot_00$i"); done

token=$("$ttt" token create --data "$work/data" bench 2>/dev/null)
"$ttt" serve --bind 127.0.0.1:0 --data "$work/data" --workers 1 >"$work/serve.out" 2>"$work/serve.log" &
server=$!
until grep -q listening "$work/serve.out" 2>/dev/null; do sleep 0.05; done
url=$(sed -n 's/^listening on //p' "$work/serve.out")
auth="Authorization: Bearer $token"
json() { python3 -c "import json,sys; print(json.load(sys.stdin)$1)"; }
# The simulation carries what `ttt analyze` reads from the run's manifest.json.
metadata=$(python3 -c "import json; m = json.load(open('$work/universe/manifest.json')); \
s = m['params']['spectrum']; print(json.dumps({'name': 'bench', \
'softening': m['softening_mpc_h'], \
'spectrum': {k: s[k] for k in ('transfer', 'gamma', 'n', 'sigma8')}}))")
sim=$(curl -sf -H "$auth" -H 'Content-Type: application/json' -d "$metadata" \
    "$url/v1/simulations" | json "['id']")
for i in 0 1 2; do
    curl -sf -o /dev/null -H "$auth" -T "$work/universe/snapshot_00$i" \
        "$url/v1/simulations/$sim/snapshots/${labels[$i]}"
done
submit() {
    curl -sf -H "$auth" -H 'Content-Type: application/json' \
        -d "{\"simulation\": $sim, \"spec\": $spec}" "$url/v1/jobs" | json "['id']"
}
# Polls with curl alone, twice a second: a client polling fast takes CPU from the job on a
# small machine. The time reported is the server's own, from submission to the result
# committed.
wait_done() {
    until curl -sf -H "$auth" "$url/v1/jobs/$1" | grep -q '"status":"succeeded"'; do
        sleep 0.5
    done
}
submitted_to_finished() {
    curl -sf -H "$auth" "$url/v1/jobs/$1" | python3 -c "import json, sys, datetime
j = json.load(sys.stdin)
t = lambda k: datetime.datetime.fromisoformat(j[k].replace('Z', '+00:00'))
print(round((t('finished_at') - t('created_at')).total_seconds(), 3))"
}
# Alternate the two, three times each, so that other load on the machine hits both alike.
cli=() service=()
for round in 1 2 3; do
    start=$(date +%s.%N)
    "$ttt" analyze --spec "$work/spec.json" --out "$work/cli.json" "${args[@]}" >/dev/null
    cli+=("$(echo "$(date +%s.%N) - $start" | bc)")
    job=$(submit)
    wait_done "$job"
    service+=("$(submitted_to_finished "$job")")
    curl -sf -H "$auth" "$url/v1/jobs/$job/result" | cmp - "$work/cli.json"
done
median() { printf '%s\n' "$@" | sort -g | sed -n 2p; }
echo "job on ${grid}³ (3 rounds, same document byte for byte):"
echo "  ttt analyze:                      ${cli[*]} s, median $(median "${cli[@]}") s"
echo "  service, submitted to finished:    ${service[*]} s, median $(median "${service[@]}") s"
curl -sf -H "$auth" "$url/v1/jobs/$job" | json "['timings']"

load() {
    for path in tables/amplitude "haloes?limit=50"; do
        echo "GET /v1/jobs/$job/$path, 50 connections, $1:"
        wrk -t2 -c50 -d10s --latency -H "$auth" "$url/v1/jobs/$job/$path" |
            grep -E 'Latency  |50%|99%|Requests/sec|Non-2xx'
    done
}
load idle
running=$(submit)
load "while job $running runs"
