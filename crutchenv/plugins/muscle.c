// crutchgait.muscle: a Hill-type hip muscle with a rigid tendon (docs/model.md sec. 4)
// and He et al. activation dynamics (sec. 6), as a MuJoCo actuator plugin.
//
// Transmission: a joint transmission whose `gear` is the moment arm d (m,
// d > 0 flexes the joint).  MuJoCo then gives actuator_length = d*q and
// actuator_velocity = d*qdot, and maps the force back as d*F, so
//   L_MT = L0 - actuator_length,   vce = -actuator_velocity / Lceopt.
// Output: actuator_force = muscle force F (N, tension positive).
// State: one activation (MJCF actdim="1"), act_dot written by this plugin.
#include "common.h"

#define MUSCLE_NAME "crutchgait.muscle"

typedef struct {
  mjtNum fmax, lceopt, width, peeslack, seeslack, l0;
  mjtNum vmax, arel, gmax, kpee, damping, strength, tact, tdeact;
} Muscle;

static const char* muscle_attributes[] = {
    "fmax", "lceopt", "width", "peeslack", "seeslack", "l0", "vmax", "arel",
    "gmax", "kpee", "damping", "strength", "tact", "tdeact"};
#define MUSCLE_NATTR (sizeof(muscle_attributes) / sizeof(muscle_attributes[0]))

static int muscle_nstate(const mjModel* m, int instance) { return 0; }

static int muscle_init(const mjModel* m, mjData* d, int instance) {
  Muscle* p = (Muscle*)malloc(sizeof(Muscle));
  if (!p) return -1;
  mjtNum* fields = (mjtNum*)p;
  for (int k = 0; k < (int)MUSCLE_NATTR; k++) {
    if (cg_read_number(m, instance, MUSCLE_NAME, muscle_attributes[k], fields + k)) {
      free(p);
      return -1;
    }
  }
  if (p->fmax < 0 || p->lceopt <= 0 || p->width <= 0 || p->vmax <= 0 || p->arel <= 0 ||
      p->gmax <= 1 || p->tact <= 0 || p->tdeact <= 0 || p->strength < 0) {
    mju_warning(MUSCLE_NAME " (plugin instance %d): non-physical parameter "
                "(need fmax>=0, lceopt>0, width>0, vmax>0, arel>0, gmax>1, tact>0, "
                "tdeact>0, strength>=0)", instance);
    free(p);
    return -1;
  }
  d->plugin_data[instance] = (uintptr_t)p;
  return 0;
}

static void muscle_destroy(mjData* d, int instance) {
  free((void*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void muscle_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                         int instance) {}

// Muscle force (N) at normalized fibre length lce, normalized velocity vce
// (Lceopt/s, lengthening positive) and activation a.
static mjtNum muscle_force(const Muscle* p, mjtNum lce, mjtNum vce, mjtNum a) {
  mjtNum x = (lce - 1) / p->width;
  mjtNum f1 = mju_exp(-x * x);
  mjtNum f2;
  if (vce < 0) {
    f2 = (p->vmax + vce) / (p->vmax - vce / p->arel);
  } else {
    mjtNum c3 = p->vmax * p->arel * (p->gmax - 1) / (p->arel + 1);
    f2 = (p->gmax * vce + c3) / (vce + c3);
  }
  mjtNum stretch = lce - p->peeslack;
  mjtNum fpee = stretch > 0 ? p->kpee * stretch * stretch : 0;
  return p->fmax * (p->strength * a * f1 * f2 + fpee + p->damping * vce);
}

static void muscle_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Muscle* p = (const Muscle*)d->plugin_data[instance];
  int i = cg_actuator_of_instance(m, instance);
  if (!p || i < 0) return;
  mjtNum lmt = p->l0 - d->actuator_length[i];
  mjtNum lce = (lmt - p->seeslack) / p->lceopt;
  mjtNum vce = -d->actuator_velocity[i] / p->lceopt;
  mjtNum a = d->act[m->actuator_actadr[i]];
  d->actuator_force[i] = muscle_force(p, lce, vce, a);
}

static void muscle_act_dot(const mjModel* m, mjData* d, int instance) {
  const Muscle* p = (const Muscle*)d->plugin_data[instance];
  int i = cg_actuator_of_instance(m, instance);
  if (!p || i < 0) return;
  int adr = m->actuator_actadr[i];
  d->act_dot[adr] = cg_activation_rate(d->ctrl[i], d->act[adr], p->tact, p->tdeact);
}

void crutchgait_register_muscle(void) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = MUSCLE_NAME;
  plugin.capabilityflags |= mjPLUGIN_ACTUATOR;
  plugin.nattribute = MUSCLE_NATTR;
  plugin.attributes = muscle_attributes;
  plugin.nstate = muscle_nstate;
  plugin.init = muscle_init;
  plugin.destroy = muscle_destroy;
  plugin.reset = muscle_reset;
  plugin.compute = muscle_compute;
  plugin.actuator_act_dot = muscle_act_dot;
  mjp_registerPlugin(&plugin);
}
