"""The decoder A/B (decoder-ab.sh): per sweep row, median sims/s old vs new (range) and the encode µs."""
import json, glob, statistics as st, collections, sys
d = sys.argv[1] if len(sys.argv) > 1 else 'docs/runs/2026-12-18-amd/decoder-ab'
rows = collections.defaultdict(lambda: collections.defaultdict(list))
for path in sorted(glob.glob(f'{d}/*.jsonl')):
    side = path.split('/')[-1].rsplit('-', 1)[0]
    for line in open(path):
        r = json.loads(line); rows[(r['net'].split(' ')[0], r['k'])][side].append(r)
print("| row | before (dd5293f) sims/s | after sims/s | after / before | encode µs per simulation, before / after | rounds |")
print("|---|---:|---:|---:|---:|---:|")
for key, sides in rows.items():
    med = {s: st.median(x['sims_per_s'] for x in v) for s, v in sides.items()}
    rng = {s: (min(x['sims_per_s'] for x in v), max(x['sims_per_s'] for x in v)) for s, v in sides.items()}
    enc = {s: st.median(x['encode_us'] for x in v) for s, v in sides.items()}
    f = lambda s: f"{med[s]:,.0f} ({rng[s][0]:,.0f}-{rng[s][1]:,.0f})"
    print(f"| {key[0]}, K = {key[1]} | {f('old')} | {f('new')} | {med['new']/med['old']:.2f} | {enc['old']:.0f} / {enc['new']:.0f} | {len(sides['old'])} / {len(sides['new'])} |")
