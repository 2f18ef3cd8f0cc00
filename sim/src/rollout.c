/* rollout.c — the ROLLOUT input's default policies, played to the end (rollout.h). */
#include "rollout.h"

unsigned tat_rollout_action(const tat_world *w, tat_rng *rng, unsigned policy) {
    if (policy != TAT_ROLLOUT_RANDOM) return TAT_ACT_IDLE;
    uint16_t mask = tat_world_valid_actions(w); /* bit a = action a */
    unsigned valid[TAT_ACTIONS], n = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (mask & (1u << a)) valid[n++] = a;
    return n ? valid[tat_rng_below(rng, n)] : TAT_ACT_IDLE;
}

tat_rollout_result tat_rollout_play(tat_world *w, tat_rng *rng, unsigned policy) {
    return tat_rollout_play_for(w, rng, policy, 0);
}

tat_rollout_result tat_rollout_play_for(tat_world *w, tat_rng *rng, unsigned policy, uint32_t max_steps) {
    tat_rollout_result r = {0.0, 0, 0, false};
    while (!tat_world_terminal(w) && !tat_world_truncated(w)) {
        if (max_steps && r.steps >= max_steps) {
            r.cut = true;
            break;
        }
        double before = tat_world_time(w);
        tat_step_result step = tat_world_step(w, rng, tat_rollout_action(w, rng, policy));
        r.steps++;
        if (step.rejected) {
            r.rejected++;
            break;
        }
        r.ret += step.reward;
        if (!tat_world_terminal(w) && !tat_world_truncated(w) && !(tat_world_time(w) > before)) break;
    }
    return r;
}
