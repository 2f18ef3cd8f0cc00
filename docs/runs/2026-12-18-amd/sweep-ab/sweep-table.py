import json, glob, statistics as st, collections
rows = collections.defaultdict(lambda: collections.defaultdict(list))
for path in sorted(glob.glob('/work/runs/sweep-ab/*.jsonl')):
    side = path.split('/')[-1].rsplit('-', 1)[0]
    for line in open(path):
        r = json.loads(line); key = (r['net'].split(' ')[0], r['k'])
        rows[key][side].append(r)
print("| row | old (d8a9fbc, 3.11) | new (807b269, 3.11) | new / old | new (807b269, 3.13) | 3.13 / 3.11 |")
print("|---|---:|---:|---:|---:|---:|")
for key, sides in rows.items():
    med = {s: st.median(x['sims_per_s'] for x in v) for s, v in sides.items()}
    rng = {s: (min(x['sims_per_s'] for x in v), max(x['sims_per_s'] for x in v)) for s, v in sides.items()}
    f = lambda s: f"{med[s]:,.0f} ({rng[s][0]:,.0f}-{rng[s][1]:,.0f})"
    print(f"| {key[0]}, K = {key[1]} | {f('old')} | {f('new')} | {med['new']/med['old']:.2f} | {f('new313')} | {med['new313']/med['new']:.2f} |")
print()
for key, sides in rows.items():
    parts = []
    for s in ('old', 'new', 'new313'):
        v = sides[s]; parts.append(f"{s}: tree {st.median(x['tree_us'] for x in v):.0f} encode {st.median(x['encode_us'] for x in v):.0f} env {st.median(x['env_us'] for x in v):.0f} net {st.median(x['network_us'] for x in v):.0f}")
    print(key, " | ".join(parts), "n", {s: len(v) for s, v in sides.items()})
