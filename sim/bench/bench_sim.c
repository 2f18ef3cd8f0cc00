/* bench_sim.c — in-process figures of libtat, printed as one JSON object:
 * steps/s under an idle and a uniformly random valid policy (median over whole
 * episodes), the cost of save and restore at 50 and 500 infected, bytes per world,
 * the survival time of both policies (mean, p10, p90 over the episodes), and the
 * cost of one ROLLOUT input of each policy from the initial state and a mid-game one
 * (t = 12 s of the random policy: the first two waves out, the third due).
 *
 *   bench_sim [episodes=1000] [seed=1] */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "encode.h"
#include "protocol.h"
#include "session.h"
#include "fixtures.h"
#include "world.h"

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static double quantile(double *v, int n, double q) {
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return v[(int)(q * (n - 1) + 0.5)];
}

static unsigned pick_action(const tat_world *w, tat_rng *policy, int random_policy) {
    if (!random_policy) return TAT_ACT_IDLE;
    uint16_t mask = tat_world_valid_actions(w);
    unsigned valid[TAT_ACTIONS], n = 0;
    for (unsigned a = 0; a < TAT_ACTIONS; a++)
        if (mask & (1u << a)) valid[n++] = a;
    return valid[tat_rng_next(policy) % n];
}

/* Whole episodes under one policy: steps/s of each episode and its survival. */
static void run_policy(const char *name, int random_policy, int episodes, uint64_t seed, const tat_params *p) {
    tat_rng rng, policy;
    tat_rng_seed(&rng, seed);
    tat_rng_seed(&policy, seed + 1);
    tat_world *w = tat_world_new(p);
    double *rate = malloc(sizeof(double) * (size_t)episodes), *survival = malloc(sizeof(double) * (size_t)episodes);
    double survival_sum = 0;
    long total_steps = 0;
    for (int e = 0; e < episodes; e++) {
        tat_world_reset(w);
        long steps = 0;
        double start = now_s(), stood = 0;
        while (!tat_world_terminal(w) && !tat_world_truncated(w)) {
            stood += tat_world_step(w, &rng, pick_action(w, &policy, random_policy)).reward;
            steps++;
        }
        rate[e] = steps / (now_s() - start);
        survival[e] = stood;
        survival_sum += stood;
        total_steps += steps;
    }
    printf("  \"%s\": {\"episodes\": %d, \"steps\": %ld, \"median_steps_per_s\": %.0f, "
           "\"survival_mean_s\": %.2f, \"survival_p10_s\": %.2f, \"survival_p90_s\": %.2f},\n",
           name, episodes, total_steps, quantile(rate, episodes, 0.5), survival_sum / episodes,
           quantile(survival, episodes, 0.1), quantile(survival, episodes, 0.9));
    free(rate);
    free(survival);
    tat_world_free(w);
}

/* Median ns of one save (world → slot) and one restore (slot → world). */
static void run_copy(int infected, const tat_params *p) {
    enum { ROUNDS = 51, REPS = 2000 };
    tat_rng rng;
    tat_rng_seed(&rng, 7);
    tat_world *w = tat_world_new(p), *slot = tat_world_new(p);
    tat_world_put_building(w, &rng, TAT_FIELD(3, 9), TAT_TURRET, 0);
    tat_world_put_building(w, &rng, TAT_FIELD(9, 9), TAT_WALL, 0);
    while (tat_world_infected_total(w) < (uint32_t)infected)
        tat_world_spawn_infected(w, &rng, 13 * tat_rng_uniform(&rng), 6 * tat_rng_uniform(&rng), true);
    double save[ROUNDS], restore[ROUNDS];
    for (int r = 0; r < ROUNDS; r++) {
        double t0 = now_s();
        for (int i = 0; i < REPS; i++) tat_world_copy(slot, w);
        double t1 = now_s();
        for (int i = 0; i < REPS; i++) tat_world_copy(w, slot);
        double t2 = now_s();
        save[r] = (t1 - t0) / REPS * 1e9;
        restore[r] = (t2 - t1) / REPS * 1e9;
    }
    printf("  \"copy_%d\": {\"infected\": %d, \"save_ns\": %.0f, \"restore_ns\": %.0f, \"world_bytes\": %zu},\n",
           infected, infected, quantile(save, ROUNDS, 0.5), quantile(restore, ROUNDS, 0.5), tat_world_memory(w));
    tat_world_free(slot);
    tat_world_free(w);
}

/* One ROLLOUT input as tat-server handles it (copy into the session's scratch world,
 * play to the end, encode the reply), from the state after `steps` seconds of the
 * random policy: median and mean µs over REPS rollouts of each policy, their mean
 * return and steps. Every rollout samples a fresh future (the stream runs on). */
static void run_rollout(const char *name, int steps, const tat_params *p) {
    enum { REPS = 2000 };
    tat_rng rng, policy;
    tat_rng_seed(&rng, 11);
    tat_rng_seed(&policy, 12);
    tat_session *s = tat_session_new(p, &rng);
    uint8_t out[TAT_MAX_OUTPUT_LEN];
    bool close = false;
    for (int i = 0; i < steps; i++)
        tat_session_input(s, (uint8_t)pick_action(tat_session_world(s), &policy, 1), out, &close);
    const tat_world *w = tat_session_world(s);
    uint8_t fields[TAT_FIELDS];
    printf("  \"rollout_%s\": {\"t\": %.0f, \"infected\": %u, \"buildings\": %d, \"rollouts\": %d", name,
           tat_world_time(w), tat_world_infected_total(w), tat_world_building_fields(w, fields), REPS);
    static const char *const policies[] = {"idle", "random"};
    for (unsigned pol = 0; pol < TAT_ROLLOUT_POLICIES; pol++) {
        double us[REPS], us_sum = 0, ret_sum = 0, steps_sum = 0;
        uint8_t in = TAT_INPUT(TAT_CTL_ROLLOUT, pol);
        tat_session_input(s, in, out, &close); /* the scratch world's arrays are grown once */
        for (int r = 0; r < REPS; r++) {
            double t0 = now_s();
            tat_session_input(s, in, out, &close);
            us[r] = (now_s() - t0) * 1e6;
            us_sum += us[r];
            double ret = tat_get_f32(out + TAT_OFF_REWARD);
            ret_sum += ret;
            steps_sum += ceil(ret / p->dt - 1e-6); /* the last step may be partial */
        }
        printf(", \"%s_median_us\": %.1f, \"%s_mean_us\": %.1f, \"%s_return_s\": %.2f, \"%s_steps\": %.1f",
               policies[pol], quantile(us, REPS, 0.5), policies[pol], us_sum / REPS, policies[pol],
               ret_sum / REPS, policies[pol], steps_sum / REPS);
    }
    printf("},\n");
    tat_session_free(s);
}

int main(int argc, char **argv) {
    int episodes = argc > 1 ? atoi(argv[1]) : 1000;
    uint64_t seed = argc > 2 ? strtoull(argv[2], NULL, 10) : 1;
    if (episodes < 1) {
        fprintf(stderr, "usage: bench_sim [episodes>=1] [seed]\n");
        return 2;
    }
    tat_params p;
    tat_params_init(&p, 1.0, 1000);
    printf("{\n");
    run_policy("idle", 0, episodes, seed, &p);
    run_policy("random", 1, episodes, seed, &p);
    run_copy(50, &p);
    run_copy(500, &p);
    run_rollout("initial", 0, &p);
    run_rollout("mid", 12, &p);
    tat_world *w = tat_world_new(&p);
    printf("  \"world_bytes_initial\": %zu\n}\n", tat_world_memory(w));
    tat_world_free(w);
    return 0;
}
