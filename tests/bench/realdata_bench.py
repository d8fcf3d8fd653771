#!/usr/bin/env python3
"""Real-data estimation benchmark: runs align_benchmark on every real bundle under a data root from
seeded random starts and prints, per scene, the share refined, the median and worst rotation error
(final pose against the published reference, over every start, refined or not) and the share made
worse than its start (by more than 0.05 deg).

usage: realdata_bench.py --bin BUILD/bin/align_benchmark --data ../shared/data
                         [--starts 1:0.05,2:0.05,3:0.05,1:0.10,2:0.10,3:0.10] [--seeds 2]
                         [--opencalib-seeds 10] [--jobs 2] [--json FILE] [--only SUBSTRING]

Three tables: (1) the given starts of each bundle (image_poses.txt), (2) OpenCalib from
--opencalib-seeds random 2 deg / 5 cm starts, (3) every bundle from every --starts entry with
--seeds seeds each. Scenes are marked with the tuning/report split (see docs/results/estimation.md).
Standard library only.
"""
import argparse, concurrent.futures, json, os, subprocess, sys, tempfile, time

# Tuning/report split: the estimator's thresholds may be chosen on TUNE; REPORT is held out.
TUNE = {'opencalib/manual0', 'opencalib/ours1', 'opencalib/ours2', 'opencalib/ours3',
        'hitsz_vlp16/f0', 'hitsz_vlp16/f1', 'hitsz_vlp16/f2', 'hitsz_vlp16/f3',
        'ouster_os64/f0', 'ouster_os64/f1', 'ouster_os64/f2'}


def bundles(root):
    found = []
    for d, _, files in os.walk(root):
        if 'image_poses.txt' in files and os.path.exists(f'{d}/ground_truth/reference_poses.txt'):
            found.append(os.path.relpath(d, root))
    return sorted(found)


def run(binary, root, bundle, deg, metres, seed):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'r.json')
        cmd = [binary, '--bundle', os.path.join(root, bundle), '--json', out]
        if deg > 0:
            cmd += ['--perturb', str(deg), str(metres), '--seed', str(seed)]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0 or not os.path.exists(out):
            return bundle, deg, metres, seed, None, r.stderr[-300:]
        return bundle, deg, metres, seed, json.load(open(out))['rows'], ''


def summarize(rows):
    e = sorted(r['rotation_error_deg'] for r in rows)
    n = len(rows)
    refined = sum(r['status'] == 'refined' for r in rows)
    within = sum(r['status'] == 'refined' and r['rotation_error_deg'] <= 0.5 for r in rows)
    worse = sum(r['rotation_error_deg'] > r['rotation_error_before_deg'] + 0.05 for r in rows)
    t = sorted(r['time_ms'] for r in rows)
    er = sorted(r['rotation_error_deg'] for r in rows if r['status'] == 'refined')
    return {'starts': n, 'refined': refined, 'refined_within_0_5_deg': within, 'worse': worse,
            'median_deg': e[n // 2] if n else 0, 'worst_deg': e[-1] if n else 0,
            'worst_refined_deg': er[-1] if er else float('nan'),
            'median_ms': t[n // 2] if n else 0}


def table(title, groups):
    print(f'\n{title}')
    print(f'  {"scene":22s} {"split":6s} {"starts":>6s} {"refined":>8s} {"<=0.5deg":>9s} '
          f'{"median":>7s} {"worst":>7s} {"worst-r":>7s} {"worse":>6s} {"ms":>6s}')
    for name in sorted(groups):
        s = summarize(groups[name])
        split = 'tune' if name in TUNE else ('report' if '/' in name else 'all')
        if '(' in name:
            split = name.split('(')[-1].rstrip(')')
        n = max(1, s['starts'])
        wr = '-' if s['worst_refined_deg'] != s['worst_refined_deg'] else f'{s["worst_refined_deg"]:.2f}'
        print(f'  {name:22s} {split:6s} {s["starts"]:6d} {100 * s["refined"] / n:7.0f}% '
              f'{100 * s["refined_within_0_5_deg"] / n:8.0f}% {s["median_deg"]:7.2f} '
              f'{s["worst_deg"]:7.2f} {wr:>7s} {100 * s["worse"] / n:5.0f}% '
              f'{s["median_ms"]:6.0f}')


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--bin', required=True)
    ap.add_argument('--data', default='../shared/data')
    ap.add_argument('--starts', default='1:0.05,2:0.05,3:0.05,1:0.10,2:0.10,3:0.10')
    ap.add_argument('--seeds', type=int, default=2)
    ap.add_argument('--opencalib-seeds', type=int, default=10)
    ap.add_argument('--jobs', type=int, default=2)
    ap.add_argument('--json')
    ap.add_argument('--only', default='')
    ap.add_argument('--from-json', help='print the tables of a saved --json run instead')
    a = ap.parse_args()
    if a.from_json:
        return report(json.load(open(a.from_json)), a, 'saved run ' + a.from_json)
    if not os.access(a.bin, os.X_OK):
        print(f'realdata_bench: {a.bin} not built'); return 2
    all_bundles = [b for b in bundles(a.data) if a.only in b]
    if not all_bundles:
        print(f'realdata_bench: no bundles under {a.data}; skipped'); return 0
    starts = [tuple(map(float, s.split(':'))) for s in a.starts.split(',') if s]
    jobs = []
    for b in all_bundles:
        jobs.append((b, 0, 0, 0, 'given'))
        if b.startswith('opencalib/'):
            jobs += [(b, 2.0, 0.05, 100 + s, 'opencalib') for s in range(a.opencalib_seeds)]
        for deg, m in starts:
            jobs += [(b, deg, m, 1 + s, 'grid') for s in range(a.seeds)]
    t0 = time.time()
    results = []
    with concurrent.futures.ThreadPoolExecutor(a.jobs) as ex:
        futs = {ex.submit(run, a.bin, a.data, b, d, m, s): kind for b, d, m, s, kind in jobs}
        for f in concurrent.futures.as_completed(futs):
            b, d, m, s, rows, err = f.result()
            if rows is None:
                print(f'realdata_bench: {b} {d} {m} {s} failed: {err}', file=sys.stderr); continue
            for r in rows:
                r.update(bundle=b, start_deg=d, start_m=m, seed=s, kind=futs[f])
                results.append(r)
    if a.json:
        with open(a.json, 'w') as f:
            json.dump(results, f)
    return report(results, a, f'{len(jobs)} runs, {time.time() - t0:.0f} s ({a.jobs} jobs)')


def report(results, a, what):
    print(f'real-data estimation benchmark: {what}, {len(results)} starts; rotation error of the '
          'final pose against the published reference (a coarse image counts with its start)')
    print('  worst = worst final error over all starts; worst-r = worst refined image')
    given = {}
    for r in results:
        if r['kind'] == 'given':
            given.setdefault(r['bundle'], []).append(r)
            given.setdefault(r['bundle'].split('/')[0] + ' (all)', []).append(r)
    table('(1) given starts (image_poses.txt)', given)
    oc = {}
    for r in results:
        if r['kind'] == 'opencalib':
            oc.setdefault(r['bundle'], []).append(r)
            oc.setdefault('opencalib (all)', []).append(r)
    if oc:
        table(f'(2) OpenCalib, {a.opencalib_seeds} random 2 deg / 5 cm starts each', oc)
    grid = {}
    for r in results:
        if r['kind'] == 'grid':
            grid.setdefault(r['bundle'], []).append(r)
            split = 'tune' if r['bundle'] in TUNE else 'report'
            grid.setdefault(f'{r["bundle"].split("/")[0]} ({split})', []).append(r)
    table(f'(3) random starts {a.starts} (deg:m), {a.seeds} seeds each', grid)
    by_start = {}
    for r in results:
        if r['kind'] == 'grid':
            by_start.setdefault(f'{r["start_deg"]:g} deg {100 * r["start_m"]:g} cm', []).append(r)
    table('(4) random starts, every scene, by start size', by_start)
    return 0


if __name__ == '__main__':
    sys.exit(main())
