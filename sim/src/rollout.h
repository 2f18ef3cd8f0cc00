/* rollout.h — a default policy played to the end of the episode: the ROLLOUT input
 * of protocol.h (docs/protocol.md), a leaf evaluation for a search, done inside the
 * simulator instead of one round trip per step.
 *
 *   tat_world_copy(scratch, world);                         // never the live world
 *   tat_rollout_result r = tat_rollout_play(scratch, &rng, TAT_ROLLOUT_RANDOM);
 *
 * Every step is exactly tat_world_step with the world's own dt, so the return equals
 * what a client stepping the same actions with the same stream would sum. */
#ifndef TAT_ROLLOUT_H
#define TAT_ROLLOUT_H

#include <stdbool.h>
#include <stdint.h>

#include "protocol.h"
#include "rng.h"
#include "world.h"

/* The outcome of one rollout. */
typedef struct {
    double ret;        /* sum of the steps' (f32) rewards: seconds the main building stood */
    uint32_t steps;    /* steps played */
    uint32_t rejected; /* steps the world rejected: 0 unless something is wrong */
    bool cut;          /* stopped by max_steps while the episode was still running */
} tat_rollout_result;

/* The action `policy` (TAT_ROLLOUT_*) plays in w's state: idle, or the k-th valid
 * action in increasing id order with k = tat_rng_below(rng, number valid) (one draw
 * from rng; idle without a draw when nothing is valid). */
unsigned tat_rollout_action(const tat_world *w, tat_rng *rng, unsigned policy);

/* Play `policy` (< TAT_ROLLOUT_POLICIES) on w step by step until the main building
 * falls or the episode reaches max_time. w is consumed: pass a scratch copy. Nothing
 * is allocated beyond what the steps themselves need (a growing horde). It always
 * ends: a rejected step, or a running episode whose clock no longer advances (dt below
 * the resolution of the clock), stops it early. An ended world gives 0 steps. */
tat_rollout_result tat_rollout_play(tat_world *w, tat_rng *rng, unsigned policy);

/* tat_rollout_play, but at most max_steps steps (0: no cap): a rollout of horizon
 * max_steps * dt, whose return is the reward of the steps played (cut set when the
 * episode was still running). tat-server's --rollout-budget. */
tat_rollout_result tat_rollout_play_for(tat_world *w, tat_rng *rng, unsigned policy, uint32_t max_steps);

#endif
