#!/usr/bin/env bash
# kill -9 limnerd in the middle of processing, restart it on the same data
# dir: queued jobs survive, the job that was running runs again, and the
# session's export equals an uninterrupted run (`limner colorize`, which the
# round-trip test shows equal to the daemon's).
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/daemon_restart"
rm -rf "$OUT" && mkdir -p "$OUT"
"$L" synth --out "$OUT/bundle" --seed 4 --points 300000 --images 8 --quiet
PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2

# With refinement: ~2 s per image job, so there is a middle to kill in.
SID=$("$L" upload "$OUT/bundle" --server "$URL" --process 2>/dev/null | tail -1)
"$L" colorize "$OUT/bundle" --out "$OUT/cli.ply" --quiet &
CLI_PID=$!
for _ in $(seq 1 300); do
  curl -sf "$URL/api/v1/sessions/$SID" >"$OUT/s.json"
  [ "$(json "$OUT/s.json" "j['jobs']['done']")" -ge 2 ] && break
  sleep 0.1
done
curl -sf "$URL/api/v1/sessions/$SID/jobs" >"$OUT/jobs_before.json"
kill -9 "$DAEMON_PID"
wait "$DAEMON_PID" 2>/dev/null || true
DAEMON_PID=""
before_done=$(json "$OUT/jobs_before.json" "sum(x['state'] == 'done' for x in j['jobs'])")
before_running=$(json "$OUT/jobs_before.json" "sum(x['state'] == 'running' for x in j['jobs'])")
before_queued=$(json "$OUT/jobs_before.json" "sum(x['state'] == 'queued' for x in j['jobs'])")
echo "killed with $before_done done, $before_running running, $before_queued queued"
[ "$before_queued" -ge 1 ] || fail "nothing was left queued at the kill: the test needs a middle"
[ "$before_running" -ge 1 ] || fail "nothing was running at the kill"

# What a kill -9 leaves (issue 18 #20): an upload body being received and a
# spill being written. A restart removes both; nothing else goes.
RUN_DIR=$(ls -d "$OUT/data/sessions/$SID/runs/"*/ | head -1)
head -c 100000 /dev/zero >"$OUT/data/sessions/$SID/uploads/0123456789ab.part"
head -c 1000 /dev/zero >"$RUN_DIR/img-7.cand.tmp.Ab12Cd"
kept_before=$(ls "$RUN_DIR" | grep -vc '\.tmp\.' || true)
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2
grep -q "requeued" "$OUT/limnerd.log" || fail "restart did not requeue the running jobs"
[ ! -e "$OUT/data/sessions/$SID/uploads/0123456789ab.part" ] || fail "a stale upload body survived the restart"
[ ! -e "$RUN_DIR/img-7.cand.tmp.Ab12Cd" ] || fail "a stale spill temporary survived the restart"
# Ours, and the temporaries of the jobs the kill interrupted.
removed=$(grep -o "removed [0-9]* files left by an interrupted run" "$OUT/limnerd.log" | grep -o "[0-9]*" | head -1)
[ "${removed:-0}" -ge 2 ] || fail "restart did not report the files it removed"
echo "ok: the restart removed $removed files a kill left (2 planted)"
[ "$(ls "$RUN_DIR" | grep -vc '\.tmp\.' || true)" -ge "$kept_before" ] || fail "the restart removed real run files"
"$L" wait "$SID" --server "$URL" --timeout 180 2>/dev/null
"$L" export "$SID" --out "$OUT/daemon.ply" --server "$URL" 2>/dev/null
curl -sf "$URL/api/v1/sessions/$SID/jobs" >"$OUT/jobs_after.json"
check "every job done after the restart" \
  "$(json "$OUT/jobs_after.json" "all(x['state'] == 'done' for x in j['jobs']) and len(j['jobs']) == 9")"
check "jobs done before the kill did not run again" \
  "$(python3 -c "
import json
b = {x['id']: x for x in json.load(open('$OUT/jobs_before.json'))['jobs']}
a = {x['id']: x for x in json.load(open('$OUT/jobs_after.json'))['jobs']}
print(all(a[i]['attempts'] == 1 for i in b if b[i]['state'] == 'done') and
      all(a[i]['attempts'] == 2 for i in b if b[i]['state'] == 'running'))
")"
wait "$CLI_PID"
same_colors "$OUT/cli.ply" "$OUT/daemon.ply"
echo "ok: after kill -9 and restart the session completes with the uninterrupted result"
