"""The search bench's server-path rows that go through TatClient (full decode of every reply) and TatLink, one by one: JSON lines."""
import json
from tat.actor.bench import SearchBenchConfig, TINY, make_inference, Actor, measure_moves, pin_one_core, ABLATION
pin_one_core(0)
cfg = SearchBenchConfig()
inference, _ = make_inference(TINY, cfg.seed)
k = max(cfg.games)
for label, options in ABLATION[:2]:
    r = measure_moves(lambda: Actor(inference, k, cfg, **options), k, cfg.moves, cfg.seconds)
    print(json.dumps({"net": label.split(" (")[0].split(",")[0], "k": k, **{key: r[key] for key in ("sims_per_s", "tree_us", "encode_us", "env_us", "network_us")}}), flush=True)
