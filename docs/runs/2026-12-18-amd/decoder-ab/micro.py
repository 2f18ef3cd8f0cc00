"""The decoders before (dd5293f) and after, in one process, alternating: decode_observation on one
sparse (20 fields) and one dense (80 fields) reply, encode_raw on B mixed replies. Before running:
  git show dd5293f:sim/python/protocol.py > /tmp/dec/oldproto.py
  git show dd5293f:actor/link.py > /tmp/dec/oldlink_src.py
then `.venv/bin/python micro.py` in a checkout of the new code."""
import sys, timeit, numpy as np
sys.path.insert(0, "/tmp/dec")
import oldproto
from tat.sim import protocol as newp
from tat.sim.observation import encode_raw as new_encode_raw, encode_states
src = open("/tmp/dec/oldlink_src.py").read()
start = src.index("_HEAD = np.dtype("); end = src.index("class TatLink:")
ns = dict(np=np, Sequence=list, encode_states=encode_states, HEADER_LEN=13, FLAG_SPARSE=2, SPARSE_PREFIX_LEN=15,
          MAP_SIZE=13, N_FIELDS=169, ProtocolError=ValueError)
exec("from __future__ import annotations\n" + src[start:end], ns)
old_encode_raw = ns["encode_raw"]
rng = np.random.default_rng(0)
def msg(n):
    g = np.zeros((13,13), np.uint8)
    idx = rng.choice(169, n, replace=False)
    g[idx % 13, idx // 13] = rng.integers(1, 100, n)
    return newp.encode_observation(1.0, 30.0, (6,6), 0b1111100000, g)
sp, de = msg(20), msg(80)
mix = [msg(int(rng.integers(0, 100))) for _ in range(64)]
for b in (1, 16, 64): np.testing.assert_array_equal(old_encode_raw(mix[:b]), new_encode_raw(mix[:b]))
def t(f, n):
    return min(timeit.repeat(f, number=n, repeat=3)) / n * 1e6
cases = [("decode sparse20", lambda m: m(sp), 20000), ("decode dense80", lambda m: m(de), 20000)]
res = {}
for rnd in range(3):
    for name, f, n in cases:
        for tag, m in (("old", oldproto.decode_observation), ("new", newp.decode_observation)):
            res.setdefault((name, tag), []).append(t(lambda: f(m), n))
    for b in (1, 4, 16, 64):
        for tag, e in (("old", old_encode_raw), ("new", new_encode_raw)):
            res.setdefault((f"encode_raw B={b}", tag), []).append(t(lambda: e(mix[:b]), 2000))
names = dict.fromkeys(k for k, _ in res)
for name in names:
    o, nw = np.median(res[(name, "old")]), np.median(res[(name, "new")])
    print(f"{name:18s} old {o:7.1f} us  new {nw:7.1f} us  new/old {nw/o:.2f}")
