// crutchgait.shoulder: a lumped shoulder torque actuator (docs/model.md sec. 5) with
// He et al. activation dynamics (sec. 6), as a MuJoCo actuator plugin.
//
// The maximal torque surface T(q, qdot) is a cubic polynomial in the joint
// angle q and velocity qdot, both in degrees (deg, deg/s), fitted to DAS3:
//   T = p00 + p10 q + p01 w + p20 q^2 + p11 q w + p02 w^2 + p21 q^2 w + p12 q w^2 + p03 w^3.
// Its arguments are held smoothly to the fit's box (angle_range_deg, +-velocity_max_deg),
// and the result is kept smoothly on the side of `sign` (+1 flexor: T >= 0,
// -1 extensor: T <= 0), so no perturbation can produce a torque of the wrong sign.
// Output: actuator_force = strength * a * T (N m); use gear="1" on a hinge.
#include "common.h"

#define SHOULDER_NAME "crutchgait.shoulder"

typedef struct {
  mjtNum coef[9];
  mjtNum qmin, qmax, wmax;            // deg, deg, deg/s
  mjtNum eps_q, eps_w, eps_torque;    // smoothing widths: deg, deg/s, N m
  mjtNum sign, strength, tact, tdeact;
} Shoulder;

static const char* shoulder_attributes[] = {
    "coef", "angle_range_deg", "velocity_max_deg", "smooth_angle_deg",
    "smooth_velocity_deg", "smooth_torque", "sign", "strength", "tact", "tdeact"};
#define SHOULDER_NATTR (sizeof(shoulder_attributes) / sizeof(shoulder_attributes[0]))

static int shoulder_nstate(const mjModel* m, int instance) { return 0; }

static int shoulder_init(const mjModel* m, mjData* d, int instance) {
  Shoulder* p = (Shoulder*)malloc(sizeof(Shoulder));
  if (!p) return -1;
  mjtNum range[2];
  int ok = cg_read_numbers(m, instance, SHOULDER_NAME, "coef", p->coef, 9) == 9 &&
           cg_read_numbers(m, instance, SHOULDER_NAME, "angle_range_deg", range, 2) == 2 &&
           !cg_read_number(m, instance, SHOULDER_NAME, "velocity_max_deg", &p->wmax) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "smooth_angle_deg", &p->eps_q) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "smooth_velocity_deg", &p->eps_w) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "smooth_torque", &p->eps_torque) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "sign", &p->sign) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "strength", &p->strength) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "tact", &p->tact) &&
           !cg_read_number(m, instance, SHOULDER_NAME, "tdeact", &p->tdeact);
  if (!ok) {
    mju_warning(SHOULDER_NAME " (plugin instance %d): need 9 'coef' values and 2 "
                "'angle_range_deg' values", instance);
    free(p);
    return -1;
  }
  p->qmin = range[0];
  p->qmax = range[1];
  if ((p->sign != 1 && p->sign != -1) || p->qmin >= p->qmax || p->wmax <= 0 ||
      p->eps_q <= 0 || p->eps_w <= 0 || p->eps_torque <= 0 || p->tact <= 0 ||
      p->tdeact <= 0 || p->strength < 0) {
    mju_warning(SHOULDER_NAME " (plugin instance %d): need sign=+1 or -1, a valid range, "
                "positive smoothing widths and time constants, strength>=0", instance);
    free(p);
    return -1;
  }
  d->plugin_data[instance] = (uintptr_t)p;
  return 0;
}

static void shoulder_destroy(mjData* d, int instance) {
  free((void*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void shoulder_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                           int instance) {}

// Sign-safe maximal torque (N m) at joint angle q (deg) and velocity w (deg/s).
static mjtNum shoulder_max_torque(const Shoulder* p, mjtNum q, mjtNum w) {
  q = cg_softclamp(q, p->qmin, p->qmax, p->eps_q);
  w = cg_softclamp(w, -p->wmax, p->wmax, p->eps_w);
  const mjtNum* c = p->coef;
  mjtNum t = c[0] + c[1] * q + c[2] * w + c[3] * q * q + c[4] * q * w + c[5] * w * w +
             c[6] * q * q * w + c[7] * q * w * w + c[8] * w * w * w;
  return p->sign * cg_softplus(p->sign * t, p->eps_torque);
}

static void shoulder_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Shoulder* p = (const Shoulder*)d->plugin_data[instance];
  int i = cg_actuator_of_instance(m, instance);
  if (!p || i < 0) return;
  int joint = m->actuator_trnid[2 * i];
  mjtNum q = d->qpos[m->jnt_qposadr[joint]] * (180.0 / mjPI);
  mjtNum w = d->qvel[m->jnt_dofadr[joint]] * (180.0 / mjPI);
  mjtNum a = d->act[m->actuator_actadr[i]];
  d->actuator_force[i] = p->strength * a * shoulder_max_torque(p, q, w);
}

static void shoulder_act_dot(const mjModel* m, mjData* d, int instance) {
  const Shoulder* p = (const Shoulder*)d->plugin_data[instance];
  int i = cg_actuator_of_instance(m, instance);
  if (!p || i < 0) return;
  int adr = m->actuator_actadr[i];
  d->act_dot[adr] = cg_activation_rate(d->ctrl[i], d->act[adr], p->tact, p->tdeact);
}

void crutchgait_register_shoulder(void) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = SHOULDER_NAME;
  plugin.capabilityflags |= mjPLUGIN_ACTUATOR;
  plugin.nattribute = SHOULDER_NATTR;
  plugin.attributes = shoulder_attributes;
  plugin.nstate = shoulder_nstate;
  plugin.init = shoulder_init;
  plugin.destroy = shoulder_destroy;
  plugin.reset = shoulder_reset;
  plugin.compute = shoulder_compute;
  plugin.actuator_act_dot = shoulder_act_dot;
  mjp_registerPlugin(&plugin);
}
