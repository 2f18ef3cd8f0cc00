"""The search benchmark's sweep rows (tat bench's own measure_moves), in whichever tree's venv runs it: JSON lines."""
import json, sys
from tat.actor.bench import SearchBenchConfig, TINY, RESNET20, make_inference, Actor, measure_moves, pin_one_core
pin_one_core(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
cfg = SearchBenchConfig()
for net, ks in ((TINY, (1, 16, 64)), (RESNET20, (1, 64))):
    inference, _ = make_inference(net, cfg.seed)
    for k in ks:
        r = measure_moves(lambda: Actor(inference, k, cfg), k, cfg.moves, cfg.seconds)
        print(json.dumps({"net": net.name, "k": k, "sims_per_s": r["sims_per_s"], "runs": r["runs_sims_per_s"],
                          "tree_us": r["tree_us"], "encode_us": r["encode_us"], "env_us": r["env_us"],
                          "network_us": r["network_us"], "simulations": r["simulations"]}), flush=True)
