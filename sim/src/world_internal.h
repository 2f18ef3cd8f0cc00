/* world_internal.h — the layout of a world, shared by the modules that implement it
 * (world.c, infected.c, buildings.c, integrate.c). Nothing outside libtat includes it.
 *
 * Continuous quantities are stored lazily: an infected's position is (x, y) at t0 plus
 * velocity · (t − t0); a health is its value at health_t minus the attackers' dps since.
 * A quantity is "settled" (rewritten at the current time) before its rate changes, which
 * is Algorithm 6.5 done only where it matters, so a step costs nothing per idle entity.
 *
 * Field crossings are events because a building may come into view or a turret's range
 * be entered. Where no building watches (no building within sqrt(29) of any field a walk
 * can touch) neither can happen, so such a *quiet* walk has only its arrival queued; its
 * field is brought up to date (infected_settle_quiet) before anything reads fields: at
 * the end of every step and before a building is placed, which may wake it. */
#ifndef TAT_WORLD_INTERNAL_H
#define TAT_WORLD_INTERNAL_H

#include "heap.h"
#include "world.h"

/* === Constants of chapter 6 =============================================== */

#define INFECTED_HEALTH 100.0
#define INFECTED_DPS 20.0
#define INFECTED_SPEED 1.0
#define TURRET_DPS 50.0
#define VISION_R2 29  /* vision and powering ranges: sqrt(29) */
#define TURRET_R2 10  /* turret attack range: sqrt(10) */
#define WAVE_PERIOD 5.0
#define CHARGE_HALF_SIDE 0.55
#define ROAM_MIN 2.0
#define ROAM_MAX 3.0
#define ROAM_WAIT 1.0
#define GOLD_PER_S_MAIN 3.0
#define GOLD_PER_S_HOUSE 2.0
#define MAX_SPAWN_PER_DESTRUCTION 100000
#define TAT_TAU 6.283185307179586476925286766559

/* === Event tags (heap.h) =================================================== */

enum { TAG_WAVE = 0, TAG_BUILDING0 = 1, TAG_INFECTED0 = 1 + TAT_FIELDS };
#define TAG_DESTROY(field) ((uint32_t)(TAG_BUILDING0 + (field)))
#define TAG_MOTION(slot) ((uint32_t)(TAG_INFECTED0 + 2 * (slot)))
#define TAG_DEATH(slot) ((uint32_t)(TAG_INFECTED0 + 2 * (slot) + 1))
#define TAG_CAPACITY(slots) ((uint32_t)(TAG_INFECTED0 + 2 * (slots)))

/* What an infected's motion event stands for. */
enum { PENDING_NONE = 0, PENDING_ARRIVE, PENDING_CROSS_X, PENDING_CROSS_Y, PENDING_WAIT_END };

/* === Entities ============================================================== */

typedef struct {
    float x, y;       /* position at time t0 (float32, thesis §6.2.1) */
    float hx, hy;     /* heading */
    float vx, vy;     /* velocity: unit length while moving, else 0 */
    double t0;
    double health;    /* at time health_t */
    double health_t;
    uint16_t turrets; /* turrets attacking it */
    int16_t field;    /* field it stands on, tracked through crossing events */
    int16_t target;   /* field of the building it charges or attacks, -1 none */
    uint8_t mode;     /* tat_infected_mode */
    uint8_t pending;  /* PENDING_*: what its queued motion event is */
    uint8_t biased;
    uint8_t alive;
    uint8_t quiet;    /* walking where no building sees: see infected_settle_quiet */
    int32_t next, prev; /* the list of infected on the same field */
} infected;

typedef struct {
    uint8_t type;       /* tat_building_type, TAT_NO_BUILDING when the field is empty */
    uint8_t powered;    /* turrets only: the field is powered */
    uint8_t list_index; /* position in world_state.building_list */
    uint32_t attackers; /* infected in combat with it */
    uint32_t pursuers;  /* infected charging or attacking it (blocks removal) */
    double health;      /* at time health_t */
    double health_t;
    int32_t turret_target; /* slot of the infected a turret attacks, -1 none */
} building;

/* Everything of fixed size: copied by one assignment. */
typedef struct {
    double time;
    double gold;
    int target_x, target_y;
    bool terminal, truncated;
    int houses;
    building fields[TAT_FIELDS];
    uint8_t powered_field[TAT_FIELDS];
    uint32_t infected_on[TAT_FIELDS];
    int32_t first_on[TAT_FIELDS]; /* head of the on-field list, -1 none */
    uint8_t building_list[TAT_FIELDS];
    int building_count;
    uint16_t watchers[TAT_FIELDS]; /* buildings within sqrt(29) of the field */
    uint32_t quiet_count;          /* infected with quiet set */
    uint32_t slots_used; /* slots 0 .. slots_used-1 have ever been used */
    uint32_t free_count;
    uint32_t alive_count;
} world_state;

struct tat_world {
    const tat_params *params;
    world_state s;
    infected *inf;        /* slots_used entries in use, inf_cap allocated */
    uint32_t *free_slots; /* free_count entries */
    uint32_t inf_cap;
    heap events;
    bool out_of_memory;   /* set mid-step; the step ends the episode */
};

/* === Geometry ============================================================== */

static inline int dist2_fields(int a, int b) {
    int dx = TAT_FIELD_X(a) - TAT_FIELD_X(b), dy = TAT_FIELD_Y(a) - TAT_FIELD_Y(b);
    return dx * dx + dy * dy;
}

static inline double field_centre_x(int f) { return TAT_FIELD_X(f) + 0.5; }
static inline double field_centre_y(int f) { return TAT_FIELD_Y(f) + 0.5; }

/* === world.c ================================================================ */

bool world_reserve_infected(tat_world *w, uint32_t need);
void world_apply_action(tat_world *w, tat_rng *rng, unsigned action);

/* === infected.c ============================================================= */

int32_t infected_spawn(tat_world *w, tat_rng *rng, double x, double y, bool biased);
void infected_position(const tat_world *w, const infected *in, double *x, double *y);
double infected_health_now(const tat_world *w, const infected *in);
void infected_on_motion_event(tat_world *w, tat_rng *rng, int32_t slot);
void infected_killed(tat_world *w, tat_rng *rng, int32_t slot);
void infected_charge(tat_world *w, int32_t slot, int field);
void infected_lost_target(tat_world *w, tat_rng *rng, int32_t slot);
void infected_add_turret(tat_world *w, int32_t slot, int delta);
int closest_visible_building(const tat_world *w, const infected *in);
void infected_settle_quiet(tat_world *w);
void infected_wake_quiet(tat_world *w);

/* === buildings.c ============================================================ */

double building_health_now(const tat_world *w, int field);
void building_add_attacker(tat_world *w, int field, int delta);
/* rng: the connection's stream, for a turret's choice of target; NULL only where no
 * turret can have a choice (the main building at reset). */
void building_place(tat_world *w, tat_rng *rng, int field, tat_building_type type, double health);
void building_remove(tat_world *w, tat_rng *rng, int field);
void building_destroyed(tat_world *w, tat_rng *rng, int field);
void turrets_notice_move(tat_world *w, tat_rng *rng, int32_t slot, int old_field, int new_field);
void turrets_forget(tat_world *w, tat_rng *rng, int32_t slot);

#endif
