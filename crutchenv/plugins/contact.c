// crutchgait.contact: the nonlinear spring-damper ground contact of
// van den Bogert et al. (2011) (docs/model.md sec. 3) at named sites, as a MuJoCo
// passive plugin.  For a site at height y above the ground (m, negative =
// penetration) moving at (xd, yd):
//   d  = 0.5*(|y| - y)
//   Fy = (k*d^3 - c*y) * (1 - b*yd)          (N, up +; c = offground_stiffness)
//   Fx = -mu * Fy * tanh(xd / (2*v0))        (N, forward +)
// Fy is not clipped (as published).  The force is applied at the site and
// added to qfrc_passive.  The ground is piecewise linear: `ground_z` heights
// at `ground_x` breakpoints (constant beyond the ends), or one flat height
// when `ground_x` is empty.  y is measured vertically; yd = vz - slope*vx.
// plugin_state holds, per site, [Fx, Fy, y] of the last evaluation, Fxs, the
// friction the last step applied (see "The friction a step applied" below),
// and Fy's slopes dFy/dy, dFy/dyd and the ground's slope there, of the last
// evaluation (the BDF2 step reads them: crutchenv/plugins/bdf2.c).
//
// Implicit friction (config `friction_actuators`, optional).  The friction is
// a very stiff viscous law (dFx/dvx = -mu Fy / (2 v0) at rest: -3.5e4 N s/m
// under body weight; eigenvalues to about -6e4 /s at a loaded crutch tip),
// which explicit integration resolves only at steps of 0.05 ms or less.
// MuJoCo's implicit integrators (implicitfast, implicit) differentiate the
// velocity terms of affine actuators, not plugin passive forces, so a slope is
// handed to them through two helper actuators per site, both with a site
// transmission at the contact site along world x (a refsite fixed in the world
// with the world's orientation, gear 1 0 0 0 0 0):
//   - a `general` actuator with gaintype affine, gainprm 0 0 1 (force =
//     ctrl * vx) whose ctrl this plugin sets to the slope g (N s/m, <= 0);
//   - a motor whose ctrl this plugin sets to -g * vx.
// Their forces cancel (g vx - g vx = 0), so every force and qacc is exactly the
// contact law above, whatever the integrator; implicitfast gets the velocity
// derivative d(qfrc)/d(qvel) = g Jx' Jx and integrates the friction implicitly.
// The slope g is the secant Fx / vx = -mu Fy tanh(x) / (2 v0 x), x = vx / (2 v0):
// the tangent dFx/dvx at and near vx = 0 (sticking), and the slope of a viscous
// law through the origin while sliding.  The tangent itself vanishes where
// tanh saturates, so a contact that slides to a stop within a step overshoots
// zero velocity with it (open loop, first 0.3 s of the shipped low-SCI gait at
// 1 ms: 0.43 mm / 0.14 deg from a converged simulation with the tangent, 0.28 mm
// / 0.07 deg with the secant).  g is 0 where Fy <= 0 (only dissipative slopes,
// so M - h qDeriv stays positive definite), and with explicit integrators
// (Euler, RK4), which do not use it: the helpers' forces are then exactly 0.
// The plugin runs in the passive stage of mj_forward, before actuation and the
// implicit integrator read ctrl, so
// each step uses the slope of its own state (checked in
// tests/test_physics_step.py).  Any ctrl a user writes to these actuators is
// overwritten; the names come in pairs (slope actuator, compensating motor) per
// site.  With `friction_actuators` empty the friction is purely explicit.
//
// The friction a step applied (plugin_state Fxs, written by the advance callback,
// which MuJoCo calls once a step has written the new qpos and qvel and before
// anything recomputes the kinematics).  At a state the loaded friction is
// ill-conditioned (|g| ~ 5e4 N s/m: 0.1 mm/s of tip velocity is 5 N).  An
// implicit step applies Fx(start) + g * (Jx(start) qvel(end) - vx(start)); Fx
// evaluated again at the step's end state instead carries a spurious
// g * h * (dJx/dt) qvel (the velocity measured with the new configuration's
// Jacobian): 15 N of 72 at the loaded crutch tip of the low-SCI gait at 1 ms,
// a force no step applies.  Fxs is the former (Fx(start) itself where g = 0:
// explicit Euler, or the contact off the ground); with RK4 it is the Fx of the
// last stage.  The evaluation at a state (mj_forward) leaves it alone.
#include <stdio.h>

#include "common.h"

#define CONTACT_MAXSITES 8
#define CONTACT_MAXGROUND 64
#define CONTACT_MAXNAME 64

typedef struct {
  int nsite;
  int site[CONTACT_MAXSITES];
  mjtNum k[CONTACT_MAXSITES], b[CONTACT_MAXSITES], mu[CONTACT_MAXSITES];
  mjtNum v0[CONTACT_MAXSITES], c[CONTACT_MAXSITES];
  int nground;                       // number of breakpoints (0: flat)
  mjtNum ground_x[CONTACT_MAXGROUND], ground_z[CONTACT_MAXGROUND];
  int implicit;                      // 1: friction derivative through helper actuators
  int act_gain[CONTACT_MAXSITES];    // id of the slope actuator
  int ctrl_gain[CONTACT_MAXSITES];   // ctrl address of the slope actuator
  int ctrl_comp[CONTACT_MAXSITES];   // ctrl address of the compensating motor
} Contact;

static const char* contact_attributes[] = {
    "sites", "stiffness", "damping", "friction", "v0", "offground_stiffness",
    "ground_x", "ground_z", "friction_actuators"};
#define CONTACT_NATTR (sizeof(contact_attributes) / sizeof(contact_attributes[0]))

// Split the whitespace-separated names of config 'sites'; returns the count.
static int contact_site_names(const mjModel* m, int instance, char names[][64], int max) {
  return cg_split_names(m, instance, "sites", names, max);
}

static int contact_nstate(const mjModel* m, int instance) {
  char names[CONTACT_MAXSITES][64];
  return CONTACT_NSTATE * contact_site_names(m, instance, names, CONTACT_MAXSITES);
}

// Read one value per site for key (a single value is broadcast to all sites).
static int contact_per_site(const mjModel* m, int instance, const char* key, mjtNum* out,
                            int nsite) {
  return cg_read_per_item(m, instance, CONTACT_NAME, key, out, nsite);
}

// Check that actuator `name` is a helper of site `site` (see the header); `gain`
// selects the derivative actuator (affine gain 0 0 1) or the compensating motor.
// Returns its ctrl address, or -1 with a warning that says what is wrong.
static int contact_helper(const mjModel* m, int instance, const char* name, int site,
                          int gain) {
  int i = mj_name2id(m, mjOBJ_ACTUATOR, name);
  const char* what = NULL;
  if (i < 0) {
    mju_warning(CONTACT_NAME " (plugin instance %d): friction_actuators: no actuator "
                "named '%s'", instance, name);
    return -1;
  }
  const mjtNum* gear = m->actuator_gear + 6 * m->actuator_outadr[i];
  const mjtNum* gp = m->actuator_gainprm + mjNGAIN * i;
  int ref = m->actuator_trnid[2 * i + 1];
  int ctrl = m->actuator_ctrladr[i];
  if (m->actuator_trntype[i] != mjTRN_SITE || m->actuator_trnid[2 * i] != site) {
    what = "needs a site transmission at its contact site";
  } else if (ref < 0 || m->site_bodyid[ref] != 0 || m->site_quat[4 * ref] != 1) {
    what = "needs a refsite fixed in the world with the world's orientation";
  } else if (gear[0] != 1 || gear[1] || gear[2] || gear[3] || gear[4] || gear[5]) {
    what = "needs gear 1 0 0 0 0 0 (world x)";
  } else if (m->actuator_dyntype[i] != mjDYN_NONE || m->actuator_biastype[i] != mjBIAS_NONE
             || m->actuator_plugin[i] >= 0) {
    what = "needs no dynamics, no bias and no plugin";
  } else if (gain && (m->actuator_gaintype[i] != mjGAIN_AFFINE || gp[0] || gp[1]
                      || gp[2] != 1)) {
    what = "(the first of a pair) needs gaintype affine with gainprm 0 0 1";
  } else if (!gain && (m->actuator_gaintype[i] != mjGAIN_FIXED || gp[0] != 1)) {
    what = "(the second of a pair) needs to be a motor (fixed gain 1)";
  } else if (m->actuator_ctrlnum[i] != 1 || m->actuator_ctrllimited[ctrl]
             || m->actuator_forcelimited[i]) {
    what = "needs one unlimited control and no force limit";
  } else if (m->actuator_damping[i] != 0 || m->actuator_armature[i] != 0
             || m->actuator_delay[i] != 0) {
    what = "needs no damping, armature or delay";
  }
  if (what) {
    mju_warning(CONTACT_NAME " (plugin instance %d): friction actuator '%s' %s", instance,
                name, what);
    return -1;
  }
  return ctrl;
}

// Read config `friction_actuators` into p (empty: explicit friction).
static int contact_helpers(const mjModel* m, int instance, Contact* p) {
  char names[2 * CONTACT_MAXSITES][CONTACT_MAXNAME];
  int n = cg_split_names(m, instance, "friction_actuators", names, 2 * CONTACT_MAXSITES);
  p->implicit = n > 0;
  if (n == 0) return 0;
  if (n != 2 * p->nsite) {
    mju_warning(CONTACT_NAME " (plugin instance %d): 'friction_actuators' needs 2 names "
                "per site (derivative actuator, compensating motor), %d in all, got %d",
                instance, 2 * p->nsite, n);
    return -1;
  }
  for (int s = 0; s < p->nsite; s++) {
    p->ctrl_gain[s] = contact_helper(m, instance, names[2 * s], p->site[s], 1);
    p->act_gain[s] = mj_name2id(m, mjOBJ_ACTUATOR, names[2 * s]);
    p->ctrl_comp[s] = contact_helper(m, instance, names[2 * s + 1], p->site[s], 0);
    if (p->ctrl_gain[s] < 0 || p->ctrl_comp[s] < 0) return -1;
  }
  return 0;
}

static int contact_init(const mjModel* m, mjData* d, int instance) {
  Contact* p = (Contact*)calloc(1, sizeof(Contact));
  if (!p) return -1;
  char names[CONTACT_MAXSITES][64];
  int n = contact_site_names(m, instance, names, CONTACT_MAXSITES);
  if (n < 1 || n > CONTACT_MAXSITES) {
    mju_warning(CONTACT_NAME " (plugin instance %d): 'sites' needs 1 to %d site names",
                instance, CONTACT_MAXSITES);
    free(p);
    return -1;
  }
  p->nsite = n;
  for (int s = 0; s < n; s++) {
    p->site[s] = mj_name2id(m, mjOBJ_SITE, names[s]);
    if (p->site[s] < 0) {
      mju_warning(CONTACT_NAME " (plugin instance %d): no site named '%s'", instance,
                  names[s]);
      free(p);
      return -1;
    }
  }
  if (contact_per_site(m, instance, "stiffness", p->k, n) ||
      contact_per_site(m, instance, "damping", p->b, n) ||
      contact_per_site(m, instance, "friction", p->mu, n) ||
      contact_per_site(m, instance, "v0", p->v0, n) ||
      contact_per_site(m, instance, "offground_stiffness", p->c, n)) {
    free(p);
    return -1;
  }
  for (int s = 0; s < n; s++) {
    if (p->v0[s] <= 0 || p->k[s] < 0) {
      mju_warning(CONTACT_NAME " (plugin instance %d): need v0 > 0 and stiffness >= 0",
                  instance);
      free(p);
      return -1;
    }
  }
  int nz = cg_read_numbers(m, instance, CONTACT_NAME, "ground_z", p->ground_z,
                           CONTACT_MAXGROUND);
  const char* gx = mj_getPluginConfig(m, instance, "ground_x");
  int nx = 0;
  if (gx && gx[0]) {
    nx = cg_read_numbers(m, instance, CONTACT_NAME, "ground_x", p->ground_x,
                         CONTACT_MAXGROUND);
  }
  if (nz < 1 || nx < 0 || (nx > 0 && nx != nz) || (nx == 0 && nz != 1)) {
    mju_warning(CONTACT_NAME " (plugin instance %d): give one 'ground_z' (flat ground) or "
                "as many 'ground_z' as 'ground_x' breakpoints", instance);
    free(p);
    return -1;
  }
  for (int j = 1; j < nx; j++) {
    if (p->ground_x[j] <= p->ground_x[j - 1]) {
      mju_warning(CONTACT_NAME " (plugin instance %d): 'ground_x' must increase", instance);
      free(p);
      return -1;
    }
  }
  p->nground = nx;
  if (contact_helpers(m, instance, p)) {
    free(p);
    return -1;
  }
  d->plugin_data[instance] = (uintptr_t)p;
  return 0;
}

static void contact_destroy(mjData* d, int instance) {
  free((void*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void contact_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                          int instance) {
  const Contact* p = (const Contact*)plugin_data;
  if (p) mju_zero(plugin_state, CONTACT_NSTATE * p->nsite);
}

// Ground height (m) and slope dz/dx at horizontal position x.
static mjtNum contact_ground(const Contact* p, mjtNum x, mjtNum* slope) {
  *slope = 0;
  if (p->nground == 0) return p->ground_z[0];
  if (x <= p->ground_x[0]) return p->ground_z[0];
  for (int j = 1; j < p->nground; j++) {
    if (x < p->ground_x[j]) {
      *slope = (p->ground_z[j] - p->ground_z[j - 1]) / (p->ground_x[j] - p->ground_x[j - 1]);
      return p->ground_z[j - 1] + *slope * (x - p->ground_x[j - 1]);
    }
  }
  return p->ground_z[p->nground - 1];
}

// The slope of the friction handed to the implicit integrator (N s/m, <= 0): the
// secant Fx / vx = -c tanh(x) / (w0 x), x = vx / w0, c = mu Fy, w0 = 2 v0 (see the
// header); 0 for c <= 0.
static mjtNum contact_slope(mjtNum c, mjtNum w0, mjtNum v) {
  if (c <= 0) return 0;
  mjtNum x = v / w0;
  mjtNum ratio = mju_abs(x) < 1e-4 ? 1 - x * x / 3 : mju_tanh(x) / x;   // tanh(x)/x
  return -c * ratio / w0;
}

// Whether the integrator integrates actuator velocity derivatives implicitly.
static int contact_implicit_integrator(const mjModel* m) {
  int i = m->opt.integrator;
  return i == mjINT_IMPLICIT || i == mjINT_IMPLICITFAST || i == mjINT_DISCRETE;
}

static void contact_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Contact* p = (const Contact*)d->plugin_data[instance];
  if (!p) return;
  mjtNum* state = d->plugin_state + m->plugin_stateadr[instance];
  int implicit = contact_implicit_integrator(m);
  mj_markStack(d);
  mjtNum* jacp = mj_stackAllocNum(d, 3 * m->nv);
  mjtNum* qforce = mj_stackAllocNum(d, m->nv);
  for (int s = 0; s < p->nsite; s++) {
    int site = p->site[s];
    const mjtNum* pos = d->site_xpos + 3 * site;
    mj_jacSite(m, d, jacp, NULL, site);
    mjtNum vel[3];
    mju_mulMatVec(vel, jacp, d->qvel, 3, m->nv);
    mjtNum slope;
    mjtNum y = pos[2] - contact_ground(p, pos[0], &slope);
    mjtNum yd = vel[2] - slope * vel[0];
    mjtNum depth = 0.5 * (mju_abs(y) - y);
    mjtNum spring = p->k[s] * depth * depth * depth - p->c[s] * y;
    mjtNum fy = spring * (1 - p->b[s] * yd);
    mjtNum th = mju_tanh(vel[0] / (2 * p->v0[s]));
    mjtNum fx = -p->mu[s] * fy * th;
    if (p->implicit) {
      // the slope only matters to implicit integrators; 0 otherwise, so that the
      // helpers' forces are exactly 0 and explicit integration is bit for bit the
      // same as without them
      mjtNum g = implicit ? contact_slope(p->mu[s] * fy, 2 * p->v0[s], vel[0]) : 0;
      d->ctrl[p->ctrl_gain[s]] = g;
      // cancel the slope actuator's force exactly: the same velocity it multiplies
      // (actuator_velocity is computed before the passive stage)
      d->ctrl[p->ctrl_comp[s]] = -g * d->actuator_velocity[p->act_gain[s]];
    }
    // the generalized force J' F with the site's own Jacobian (what mj_applyFT
    // at the site computes, without building the Jacobian again)
    mjtNum force[3] = {fx, 0, fy};
    mju_mulMatTVec(qforce, jacp, force, 3, m->nv);
    mju_addTo(d->qfrc_passive, qforce, m->nv);
    mjtNum* out = state + CONTACT_NSTATE * s;
    out[CONTACT_FX] = fx;
    out[CONTACT_FY] = fy;
    out[CONTACT_Y] = y;
    // d spring / dy = -3 k d^2 - c in contact (d = -y), -c off the ground
    out[CONTACT_DFY_DY] = (-3 * p->k[s] * depth * depth - p->c[s]) * (1 - p->b[s] * yd);
    out[CONTACT_DFY_DYD] = -p->b[s] * spring;
    out[CONTACT_SLOPE] = slope;
  }
  mj_freeStack(d);
}

// After a step: Fxs, the friction it applied (see the header).  The kinematics,
// the helpers' ctrl (the slope g) and actuator_velocity (vx) are still those of
// the step's start, qvel is the new one.
static void contact_advance(const mjModel* m, mjData* d, int instance) {
  const Contact* p = (const Contact*)d->plugin_data[instance];
  if (!p) return;
  mjtNum* state = d->plugin_state + m->plugin_stateadr[instance];
  mj_markStack(d);
  mjtNum* jacp = mj_stackAllocNum(d, 3 * m->nv);
  for (int s = 0; s < p->nsite; s++) {
    mjtNum fx = state[CONTACT_NSTATE * s + CONTACT_FX];
    mjtNum g = p->implicit ? d->ctrl[p->ctrl_gain[s]] : 0;
    if (g != 0) {
      mj_jacSite(m, d, jacp, NULL, p->site[s]);
      mjtNum vx_end = mju_dot(jacp, d->qvel, m->nv);     // row x, start configuration
      fx += g * (vx_end - d->actuator_velocity[p->act_gain[s]]);
    }
    state[CONTACT_NSTATE * s + CONTACT_FXS] = fx;
  }
  mj_freeStack(d);
}

void crutchgait_register_contact(void) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = CONTACT_NAME;
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;
  plugin.nattribute = CONTACT_NATTR;
  plugin.attributes = contact_attributes;
  plugin.nstate = contact_nstate;
  plugin.init = contact_init;
  plugin.destroy = contact_destroy;
  plugin.reset = contact_reset;
  plugin.compute = contact_compute;
  plugin.advance = contact_advance;
  mjp_registerPlugin(&plugin);
}
