// crutchgait.contact: the nonlinear spring-damper ground contact of
// van den Bogert et al. (2011) (MODEL.md sec. 2) at named sites, as a MuJoCo
// passive plugin.  For a site at height y above the ground (m, negative =
// penetration) moving at (xd, yd):
//   d  = 0.5*(|y| - y)
//   Fy = (k*d^3 - c*y) * (1 - b*yd)          (N, up +; c = offground_stiffness)
//   Fx = -mu * Fy * tanh(xd / (2*v0))        (N, forward +)
// Fy is not clipped (as published).  The force is applied at the site and
// added to qfrc_passive.  The ground is piecewise linear: `ground_z` heights
// at `ground_x` breakpoints (constant beyond the ends), or one flat height
// when `ground_x` is empty.  y is measured vertically; yd = vz - slope*vx.
// plugin_state holds, per site, [Fx, Fy, y] of the last evaluation.
#include <stdio.h>

#include "common.h"

#define CONTACT_NAME "crutchgait.contact"
#define CONTACT_MAXSITES 8
#define CONTACT_MAXGROUND 64

typedef struct {
  int nsite;
  int site[CONTACT_MAXSITES];
  mjtNum k[CONTACT_MAXSITES], b[CONTACT_MAXSITES], mu[CONTACT_MAXSITES];
  mjtNum v0[CONTACT_MAXSITES], c[CONTACT_MAXSITES];
  int nground;                       // number of breakpoints (0: flat)
  mjtNum ground_x[CONTACT_MAXGROUND], ground_z[CONTACT_MAXGROUND];
} Contact;

static const char* contact_attributes[] = {
    "sites", "stiffness", "damping", "friction", "v0", "offground_stiffness",
    "ground_x", "ground_z"};
#define CONTACT_NATTR (sizeof(contact_attributes) / sizeof(contact_attributes[0]))

// Split the whitespace-separated names of config 'sites'; returns the count.
static int contact_site_names(const mjModel* m, int instance, char names[][64], int max) {
  return cg_split_names(m, instance, "sites", names, max);
}

static int contact_nstate(const mjModel* m, int instance) {
  char names[CONTACT_MAXSITES][64];
  return 3 * contact_site_names(m, instance, names, CONTACT_MAXSITES);
}

// Read one value per site for key (a single value is broadcast to all sites).
static int contact_per_site(const mjModel* m, int instance, const char* key, mjtNum* out,
                            int nsite) {
  int got = cg_read_numbers(m, instance, CONTACT_NAME, key, out, nsite);
  if (got == 1) {
    for (int s = 1; s < nsite; s++) out[s] = out[0];
    return 0;
  }
  if (got != nsite) {
    mju_warning(CONTACT_NAME " (plugin instance %d): '%s' needs 1 or %d values", instance,
                key, nsite);
    return -1;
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
  if (p) mju_zero(plugin_state, 3 * p->nsite);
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

static void contact_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Contact* p = (const Contact*)d->plugin_data[instance];
  if (!p) return;
  mjtNum* state = d->plugin_state + m->plugin_stateadr[instance];
  mj_markStack(d);
  mjtNum* jacp = mj_stackAllocNum(d, 3 * m->nv);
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
    mjtNum fy = (p->k[s] * depth * depth * depth - p->c[s] * y) * (1 - p->b[s] * yd);
    mjtNum fx = -p->mu[s] * fy * mju_tanh(vel[0] / (2 * p->v0[s]));
    mjtNum force[3] = {fx, 0, fy};
    mjtNum torque[3] = {0, 0, 0};
    mj_applyFT(m, d, force, torque, pos, m->site_bodyid[site], d->qfrc_passive);
    state[3 * s + 0] = fx;
    state[3 * s + 1] = fy;
    state[3 * s + 2] = y;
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
  mjp_registerPlugin(&plugin);
}
