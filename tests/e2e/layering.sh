#!/usr/bin/env bash
# The layering of docs/architecture.md, checked on every #include: each
# folder includes only itself and the folders below it. The link graph
# (one CMake library per folder) enforces the same for symbols; this makes
# a header-only arrow back up fail too, naming the file and line.
source "$(dirname "$0")/lib.sh"
python3 - "$LIMNER_ROOT" <<'PY'
import os, re, sys
root = sys.argv[1]
engine = ['engine/core', 'engine/io', 'engine/color', 'engine/align', 'engine/pipeline']
allowed = {
    'engine/core': ['engine/core'],
    'engine/io': ['engine/core', 'engine/io'],
    'engine/color': ['engine/core', 'engine/color'],
    'engine/align': ['engine/core', 'engine/color', 'engine/align'],
    'engine/pipeline': engine,
    'engine/synth': engine + ['engine/synth'],
    'storage': engine + ['storage'],
    'storage/viewer': engine + ['storage', 'storage/viewer'],
    'service': engine + ['storage', 'storage/viewer', 'service'],
    'server/cli': engine + ['engine/synth', 'storage', 'service', 'server/cli'],
    'server/daemon': engine + ['storage', 'storage/viewer', 'service', 'server/daemon'],
}
# Tests may also use the synthetic rig and the shared test helpers.
test_extra = ['engine/synth', 'tests/support']
bad = 0
checked = 0
for folder, ok in allowed.items():
    d = os.path.join(root, folder)
    for f in sorted(os.listdir(d)):
        if not f.endswith(('.h', '.cc')):
            continue
        checked += 1
        permitted = ok + (test_extra if f.endswith('_test.cc') else [])
        for n, line in enumerate(open(os.path.join(d, f)), 1):
            m = re.match(r'#include "([^"]+)/[^/"]+"', line)
            if not m:
                continue
            if m.group(1) not in permitted:
                print(f'{folder}/{f}:{n}: includes {m.group(1)}/, above {folder}/')
                bad += 1
print(f'layering: {checked} files, {bad} includes against the layering')
sys.exit(1 if bad or checked < 100 else 0)
PY
echo "ok: no include runs back up the layers"
