#!/usr/bin/env bash
# The viewer on a real scene: the OpenCalib scan ours3 (tests/data/opencalib,
# Apache-2.0) uploaded to limnerd, refined and colored, then opened in
# headless Chromium (tests/browser/first_frame.mjs), looking through the
# image (?view=frame.png). Checks that a colored
# frame is drawn with every point of the session reachable, and saves the
# screenshot the README shows ($LIMNER_TEST_OUT/viewer_real/viewer_real.png).
source "$(dirname "$0")/daemon_lib.sh"
OUT="$LIMNER_TEST_OUT/viewer_real"
rm -rf "$OUT" && mkdir -p "$OUT"
WEB_DIST="${LIMNER_WEB_DIST:-$LIMNER_ROOT/web/dist}"
[ -f "$WEB_DIST/index.html" ] || fail "no built viewer in $WEB_DIST (tests/run.sh builds it)"
SCENE="$LIMNER_ROOT/tests/data/opencalib/ours3"

PORT=$(free_port)
URL="http://127.0.0.1:$PORT"
start_daemon "$OUT/data" "$PORT" "$OUT/limnerd.log" --threads 2 --web-dir "$WEB_DIST"
SID=$("$L" upload "$SCENE" --server "$URL" --process 2>"$OUT/upload.err" | tail -1)
[[ "$SID" =~ ^[0-9a-f]{16}$ ]] || { cat "$OUT/upload.err"; fail "upload printed '$SID' as the session id"; }
"$L" wait "$SID" --server "$URL" --timeout 300 2>/dev/null
curl -sf "$URL/api/v1/sessions/$SID/images" -o "$OUT/images.json" || fail "GET images"
check "the real image was refined" \
  "$(json "$OUT/images.json" "[i['status'] for i in (j['images'] if isinstance(j, dict) else j)] == ['refined']")"

(cd "$LIMNER_ROOT/tests/browser" && SETTLE_MS=60000 VIEW=frame.png node first_frame.mjs "$URL" "$SID" \
  "$OUT/first_frame.json" "$OUT/viewer_real.png") >/dev/null || { cat "$OUT/first_frame.json"; fail "viewer did not draw a colored frame"; }
check "a colored frame was drawn" "$(json "$OUT/first_frame.json" "j['first_colored_frame_ms'] > 0")"
check "the view through the image settled with points drawn" \
  "$(json "$OUT/first_frame.json" "j['settled'] and j['points_drawn'] > 10000 and j['points_total'] == 85546")"
check "no page errors" "$(json "$OUT/first_frame.json" "j['page_errors'] == []")"
echo "ok: real-scene viewer: $(json "$OUT/first_frame.json" "f\"{j['points_total']} points, first colored frame {j['first_colored_frame_ms']} ms\"")"
