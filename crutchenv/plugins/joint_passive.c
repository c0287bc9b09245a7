// crutchgait.joint_passive: passive joint moments (docs/model.md sec. 7) on named
// hinge joints, as a MuJoCo passive plugin:
//   M = -K1*q - B*qdot + K2*max(0, qmin - q)^2 - K2*max(0, q - qmax)^2   (N m)
// q in rad; the range is configured in degrees (qmin_deg, qmax_deg).
// plugin_state holds the last moment of each joint.

#include "common.h"

#define PASSIVE_NAME "crutchgait.joint_passive"
#define PASSIVE_MAXJOINTS 16

typedef struct {
  int njoint;
  int qposadr[PASSIVE_MAXJOINTS], dofadr[PASSIVE_MAXJOINTS];
  mjtNum k1[PASSIVE_MAXJOINTS], b[PASSIVE_MAXJOINTS], k2[PASSIVE_MAXJOINTS];
  mjtNum qmin[PASSIVE_MAXJOINTS], qmax[PASSIVE_MAXJOINTS];
} JointPassive;

static const char* passive_attributes[] = {"joints", "k1", "b", "k2", "qmin_deg", "qmax_deg"};
#define PASSIVE_NATTR (sizeof(passive_attributes) / sizeof(passive_attributes[0]))

static int passive_joint_names(const mjModel* m, int instance, char names[][64], int max) {
  return cg_split_names(m, instance, "joints", names, max);
}

static int passive_nstate(const mjModel* m, int instance) {
  char names[PASSIVE_MAXJOINTS][64];
  return passive_joint_names(m, instance, names, PASSIVE_MAXJOINTS);
}

static int passive_init(const mjModel* m, mjData* d, int instance) {
  JointPassive* p = (JointPassive*)calloc(1, sizeof(JointPassive));
  if (!p) return -1;
  char names[PASSIVE_MAXJOINTS][64];
  int n = passive_joint_names(m, instance, names, PASSIVE_MAXJOINTS);
  if (n < 1 || n > PASSIVE_MAXJOINTS) {
    mju_warning(PASSIVE_NAME " (plugin instance %d): 'joints' needs 1 to %d joint names",
                instance, PASSIVE_MAXJOINTS);
    free(p);
    return -1;
  }
  p->njoint = n;
  for (int j = 0; j < n; j++) {
    int id = mj_name2id(m, mjOBJ_JOINT, names[j]);
    if (id < 0 || m->jnt_type[id] != mjJNT_HINGE) {
      mju_warning(PASSIVE_NAME " (plugin instance %d): no hinge joint named '%s'", instance,
                  names[j]);
      free(p);
      return -1;
    }
    p->qposadr[j] = m->jnt_qposadr[id];
    p->dofadr[j] = m->jnt_dofadr[id];
  }
  mjtNum* lists[] = {p->k1, p->b, p->k2, p->qmin, p->qmax};
  for (int k = 0; k < 5; k++) {
    if (cg_read_numbers(m, instance, PASSIVE_NAME, passive_attributes[k + 1], lists[k],
                        PASSIVE_MAXJOINTS) != n) {
      mju_warning(PASSIVE_NAME " (plugin instance %d): '%s' needs one value per joint (%d)",
                  instance, passive_attributes[k + 1], n);
      free(p);
      return -1;
    }
  }
  for (int j = 0; j < n; j++) {
    p->qmin[j] *= mjPI / 180.0;
    p->qmax[j] *= mjPI / 180.0;
  }
  d->plugin_data[instance] = (uintptr_t)p;
  return 0;
}

static void passive_destroy(mjData* d, int instance) {
  free((void*)d->plugin_data[instance]);
  d->plugin_data[instance] = 0;
}

static void passive_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                          int instance) {
  const JointPassive* p = (const JointPassive*)plugin_data;
  if (p) mju_zero(plugin_state, p->njoint);
}

static void passive_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const JointPassive* p = (const JointPassive*)d->plugin_data[instance];
  if (!p) return;
  mjtNum* state = d->plugin_state + m->plugin_stateadr[instance];
  for (int j = 0; j < p->njoint; j++) {
    mjtNum q = d->qpos[p->qposadr[j]];
    mjtNum qd = d->qvel[p->dofadr[j]];
    mjtNum below = p->qmin[j] - q > 0 ? p->qmin[j] - q : 0;
    mjtNum above = q - p->qmax[j] > 0 ? q - p->qmax[j] : 0;
    mjtNum moment = -p->k1[j] * q - p->b[j] * qd + p->k2[j] * (below * below - above * above);
    d->qfrc_passive[p->dofadr[j]] += moment;
    state[j] = moment;
  }
}

void crutchgait_register_joint_passive(void) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = PASSIVE_NAME;
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;
  plugin.nattribute = PASSIVE_NATTR;
  plugin.attributes = passive_attributes;
  plugin.nstate = passive_nstate;
  plugin.init = passive_init;
  plugin.destroy = passive_destroy;
  plugin.reset = passive_reset;
  plugin.compute = passive_compute;
  mjp_registerPlugin(&plugin);
}
