// Shared helpers of the crutchgait MuJoCo plugins: config parsing, smooth
// saturation and the He et al. (1991) activation dynamics.
//
// Every number a plugin uses is read from its MJCF config in `init`; nothing
// physical is hard-coded here.  A missing or malformed value makes `init`
// fail with a warning that names the plugin, the key and the instance.
#ifndef CRUTCHGAIT_COMMON_H_
#define CRUTCHGAIT_COMMON_H_

#include <stdlib.h>
#include <string.h>

#include <mujoco/mujoco.h>

// The contact plugin's name and its plugin_state per site (the BDF2 step reads
// and writes it too): Fx, Fy at the state, the height y, Fxs the step's friction,
// and at the state Fy's slopes dFy/dy (N/m) and dFy/dyd (N s/m) and the ground's
// slope dz/dx under the site (y, yd: the site's height above the ground and its
// rate, crutchenv/plugins/contact.c).
#define CONTACT_NAME "crutchgait.contact"
#define CONTACT_NSTATE 7
#define CONTACT_FX 0
#define CONTACT_FY 1
#define CONTACT_Y 2
#define CONTACT_FXS 3
#define CONTACT_DFY_DY 4
#define CONTACT_DFY_DYD 5
#define CONTACT_SLOPE 6

// Read up to `n` whitespace-separated numbers of config key `key` into `out`.
// Returns how many were read, or -1 (with a warning) if the key is missing,
// a token is not a number, or more than `n` numbers are given.
static inline int cg_read_numbers(const mjModel* m, int instance, const char* plugin,
                           const char* key, mjtNum* out, int n) {
  const char* text = mj_getPluginConfig(m, instance, key);
  if (!text || !text[0]) {
    mju_warning("%s (plugin instance %d): missing config '%s'", plugin, instance, key);
    return -1;
  }
  int count = 0;
  const char* p = text;
  while (*p) {
    while (*p == ' ' || *p == '\t' || *p == '\n' || *p == ',') p++;
    if (!*p) break;
    char* end = NULL;
    double v = strtod(p, &end);
    if (end == p) {
      mju_warning("%s (plugin instance %d): config '%s' = '%s' is not a list of numbers",
                  plugin, instance, key, text);
      return -1;
    }
    if (count == n) {
      mju_warning("%s (plugin instance %d): config '%s' has more than %d values",
                  plugin, instance, key, n);
      return -1;
    }
    out[count++] = v;
    p = end;
  }
  return count;
}

// Read exactly one number.  Returns 0 on success, -1 on failure.
static inline int cg_read_number(const mjModel* m, int instance, const char* plugin,
                          const char* key, mjtNum* out) {
  int got = cg_read_numbers(m, instance, plugin, key, out, 1);
  if (got != 1) {
    if (got == 0) {
      mju_warning("%s (plugin instance %d): config '%s' is empty", plugin, instance, key);
    }
    return -1;
  }
  return 0;
}

// Split the whitespace-separated names of config `key` (up to `max` names of
// fewer than 64 characters are stored); returns how many names there are.
static inline int cg_split_names(const mjModel* m, int instance, const char* key,
                                 char names[][64], int max) {
  const char* text = mj_getPluginConfig(m, instance, key);
  int n = 0;
  if (!text) return 0;
  const char* p = text;
  while (*p) {
    while (*p == ' ' || *p == '\t' || *p == '\n') p++;
    if (!*p) break;
    int len = 0;
    while (p[len] && p[len] != ' ' && p[len] != '\t' && p[len] != '\n') len++;
    if (n < max && len < 64) {
      memcpy(names[n], p, len);
      names[n][len] = 0;
    }
    n++;
    p += len;
  }
  return n;
}

// Read one value per item (site, joint) of config `key` into `out`: `n` values, or
// one broadcast to all.  Returns 0, or -1 with a warning naming the plugin.
static inline int cg_read_per_item(const mjModel* m, int instance, const char* plugin,
                                   const char* key, mjtNum* out, int n) {
  int got = cg_read_numbers(m, instance, plugin, key, out, n);
  if (got == 1) {
    for (int s = 1; s < n; s++) out[s] = out[0];
    return 0;
  }
  if (got != n) {
    mju_warning("%s (plugin instance %d): '%s' needs 1 or %d values", plugin, instance,
                key, n);
    return -1;
  }
  return 0;
}

// Smooth maximum of y and 0: 0.5*(y + sqrt(y^2 + eps^2)).  Always > 0 for eps > 0,
// tends to max(0, y) as eps -> 0.  The CasADi side uses the same formula.
static inline mjtNum cg_softplus(mjtNum y, mjtNum eps) {
  return 0.5 * (y + mju_sqrt(y * y + eps * eps));
}

// Smooth clamp of x to [lo, hi] with smoothing width eps (same units as x).
static inline mjtNum cg_softclamp(mjtNum x, mjtNum lo, mjtNum hi, mjtNum eps) {
  return lo + cg_softplus(x - lo, eps) - cg_softplus(x - hi, eps);
}

// He et al. (1991) first-order activation dynamics:
//   adot = (u - a) * (u / Tact + (1 - u) / Tdeact),  u clamped to [0, 1].
static inline mjtNum cg_activation_rate(mjtNum u, mjtNum a, mjtNum tact, mjtNum tdeact) {
  if (u < 0) u = 0;
  if (u > 1) u = 1;
  return (u - a) * (u / tact + (1 - u) / tdeact);
}

// Find the actuator that belongs to a plugin instance; -1 if none.
static inline int cg_actuator_of_instance(const mjModel* m, int instance) {
  for (int i = 0; i < m->nu; i++) {
    if (m->actuator_plugin[i] == instance) return i;
  }
  return -1;
}

#endif  // CRUTCHGAIT_COMMON_H_
