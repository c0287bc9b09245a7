// crutchgait.bdf2: a second-order step inside mj_step (linearly implicit BDF2,
// blended with the trapezoidal rule at equal steps).
//
// MuJoCo's steps differentiate the forces in velocity only and move the
// positions with the new velocities; at 1 ms the closed loop of a gait then
// lies up to 3.6 mm / 1.4 deg from a converged run (README, "Physics step").
// This plugin replaces the result of MuJoCo's Euler step by a linearly
// implicit two-step step of the whole ODE y' = F(y), y = (qpos, qvel, act),
// F = (qvel, qacc, act_dot):
//
//   (I - g J) dy = r,  r = c (y_n - y_{n-1}) + gf F(y_n)
//
// (bdf2_coefficients).  At a step as long as the last: the blend (1 - B) BDF2
// + B trapezoid, B = BDF2_BLEND = 0.7, a2 y_{n+1} + a1 y_n + a0 y_{n-1} =
// h (b2 F_{n+1} + b1 F_n) with a2 = 3/2 - B/2, a0 = (1 - B)/2, b2 = 1 - B/2,
// b1 = B/2, linearized at y_n: g = h b2 / a2, c = a0 / a2, gf = h / a2.  It is
// second order, with the error constant 1/3 - B/4 (BDF2's 1/3: the closed loop
// of the high-SCI gait 0.78 mm off a converged run with BDF2, 0.51 mm with the
// blend), and A-stable; its parasitic root at infinity is -B / (2 - B) (-0.54;
// BDF2's 0), so a stiff mode decays by that factor per step.  Where the step
// changes (w = h / h_prev != 1): variable-step BDF2, g = gf = h (1 + w) /
// (1 + 2w), c = w^2 / (1 + 2w).  The first step after a start, or after
// anything wrote the state, is linearly implicit Euler: r = h F(y_n), g = h.
// Where the excitations changed since the last step, act_dot jumps, and a
// two-step method across that kink is first order in h: the activations' rows
// take the Euler step there, the rest the two-step step.
//
// F(y_n) is the step's own forward pass; the Jacobian comes from the model's
// analytic derivatives, a shared library generated from the CasADi model
// (crutchenv.bdf2, config `library`): R_y, the Jacobian of the implicit
// residual M qdd + c - tau in the state at qdd = qacc, and D = d act_dot / d act,
// diagonal (each activation's dynamics are its own: crutchenv.bdf2 refuses a
// model otherwise) and so passed as its diagonal.  As J = -M^-1 R_y, the
// system of size nx falls into da_i = r_a,i / (1 - g D_ii) and
//   (M + g R_v + g^2 R_q) dv = M r_v - g R_q r_q - g R_a da,  dq = r_q + g dv.
// The forces stay those of the other plugins (one force law, in C); only the
// integration changes.
//
// The contact friction Fx = -mu Fy tanh(vx / 2 v0) saturates: linearized at a
// sliding point, its tangent is nearly flat, and at the step where the point
// comes to rest the linear step overshoots through zero (one step of friction
// the wrong way); where the load rises in that step (a foot strike), the
// Jacobian's Fy term also adds the rise as friction at the sliding velocity.
// So the friction at the step's end is solved per contact point: the linear
// step (the tangents) plus a force c_s along x at each loaded site, such that
// the site's friction at the step's end is the law's at its end velocity and
// at the linear step's normal force there (held through the solve; both
// linear in the step with the start's Jacobians; Fy's slopes in the height
// above the ground and its rate are the contact's, in its plugin_state).  Each
// c_s moves the velocities by g c_s A^-1 Jx_s' (A the velocity system's
// matrix, factorized once), so each site's residual is a scalar function of
// the c's, rising in its own (bdf2_residual): Newton's method per site, kept
// inside a bracket, the sites swept in turn until none moves (up to
// BDF2_SWEEPS; a site left unconverged keeps the linear step).  A site whose
// residual at c = 0 is below BDF2_FORCE_TOL (0.1%) of mu Fy keeps the linear
// step (the contact's sites, mu and v0 are read from its config).  This replaced a secant iteration (the chord of the law in
// place of the tangent, re-solved up to 10 times), which held the start's Fy
// and could cycle between two iterates without converging.
//
// The friction a step applied (the contact's record, Fxs) is the mean over the
// step consistent with the step's velocity update, written at the forward pass
// at the step's end state (bdf2_compute).
//
// plugin_state: the step's start y_n (written by compute, at the forward pass
// of every step), y_{n-1}, the state the last step wrote, the last step's
// length h_prev (s; 0 before the first step), its excitations and the friction
// record's weights, means and the step's start friction.  A start other than
// the state the last step wrote (a reset, a push, a state set from outside)
// restarts with the Euler step.
#include <dlfcn.h>
#include <stdio.h>

#include "common.h"

#define BDF2_NAME "crutchgait.bdf2"

typedef long long cg_int;     // casadi_int
typedef int (*cg_derivatives)(const double** arg, double** res, cg_int* iw, double* w,
                              int mem);
typedef int (*cg_work)(cg_int* sz_arg, cg_int* sz_res, cg_int* sz_iw, cg_int* sz_w);

#define BDF2_MAXSITES 8
#define BDF2_BLEND 0.7           // the trapezoid's share of the step at equal steps
#define BDF2_FORCE_TOL 1e-3      // x mu Fy: a smaller friction correction is left out
#define BDF2_SOLVE_TOL 1e-9      // x mu Fy: the friction's residual at convergence
#define BDF2_NEWTON_ITERATIONS 30
#define BDF2_SWEEPS 10

typedef struct {
  void* library;
  cg_derivatives derivatives;
  cg_int* iw;
  double* w;
  int nu;                     // excitations: ctrl[:nu] (the friction helpers follow)
  int nsite;                  // the contact's sites (0: no contact instance)
  int site[BDF2_MAXSITES];
  int fx_adr[BDF2_MAXSITES];  // plugin_state addresses of each site's Fx, Fy (at the
  int fy_adr[BDF2_MAXSITES];  // state) and Fxs (the step's friction record)
  int fxs_adr[BDF2_MAXSITES];
  int dfy_adr[BDF2_MAXSITES]; // ... and of its dFy/dy, dFy/dyd and the ground's slope
  mjtNum mu[BDF2_MAXSITES], w0[BDF2_MAXSITES];     // friction, 2 v0 (m/s)
  // the step's work arrays (one allocation, sized at init): the right-hand
  // side r and increment dy (nx), R (nv x nx), D's diagonal (na), M (nv x nv),
  // the velocities' right-hand side b (nv), the sites' x rows jx (nsite x nv),
  // jacp (3 x nv), the velocity system's matrix A (nv x nv, factorized in
  // place, its row pivots piv), the rows jy of the sites' height above the
  // ground (nsite x nv) and the velocity responses wx = A^-1 Jx' (nsite x nv)
  mjtNum* buffer;
  mjtNum *r, *dy, *R, *D, *M, *b, *jx, *jacp, *A, *jy, *wx;
  int* piv;
} Bdf2;

static const char* bdf2_attributes[] = {"library", "excitations"};
#define BDF2_NATTR (sizeof(bdf2_attributes) / sizeof(bdf2_attributes[0]))

static int bdf2_nx(const mjModel* m) { return m->nq + m->nv + m->na; }

// The number of excitations in the config (0 if malformed: init then fails).
static int bdf2_nu(const mjModel* m, int instance) {
  mjtNum nu = 0;
  cg_read_number(m, instance, BDF2_NAME, "excitations", &nu);
  return nu > 0 && nu <= m->nu ? (int)nu : 0;
}

// plugin_state: start, previous, written (nx each), h_prev, the last step's
// excitations (nu), the friction record's weights (3) and per site the last
// step's mean friction, the one before and the step's start friction
// (BDF2_MAXSITES each).
static int bdf2_nstate(const mjModel* m, int instance) {
  return 3 * bdf2_nx(m) + 1 + bdf2_nu(m, instance) + 3 + 3 * BDF2_MAXSITES;
}
// Variable-step BDF2 is zero-stable for w < 1 + sqrt(2); a step that grows more
// than this restarts (Euler).  crutchenv.bdf2.MAX_STEP_RATIO is the same.
#define BDF2_MAX_RATIO 2.4

static int bdf2_check_model(const mjModel* m, int instance) {
  for (int j = 0; j < m->njnt; j++) {
    if (m->jnt_type[j] != mjJNT_HINGE && m->jnt_type[j] != mjJNT_SLIDE) {
      mju_warning(BDF2_NAME " (plugin instance %d): needs hinge and slide joints only "
                  "(joint %d is neither)", instance, j);
      return -1;
    }
  }
  return 0;
}

// The contact instance's sites, friction and v0 (its config) into p; 0 on
// success, also when the model has no contact instance (nsite = 0).
static int bdf2_read_contact(const mjModel* m, int instance, Bdf2* p) {
  for (int i = 0; i < m->nplugin; i++) {
    const mjpPlugin* plugin = mjp_getPluginAtSlot(m->plugin[i]);
    if (!plugin || strcmp(plugin->name, CONTACT_NAME) != 0) continue;
    char names[BDF2_MAXSITES][64];
    int n = cg_split_names(m, i, "sites", names, BDF2_MAXSITES);
    if (n < 1 || n > BDF2_MAXSITES) {
      mju_warning(BDF2_NAME " (plugin instance %d): the contact needs 1 to %d sites",
                  instance, BDF2_MAXSITES);
      return -1;
    }
    mjtNum v0[BDF2_MAXSITES];
    if (cg_read_per_item(m, i, BDF2_NAME, "friction", p->mu, n) ||
        cg_read_per_item(m, i, BDF2_NAME, "v0", v0, n)) {
      return -1;
    }
    for (int s = 0; s < n; s++) {
      p->site[s] = mj_name2id(m, mjOBJ_SITE, names[s]);
      int base = m->plugin_stateadr[i] + CONTACT_NSTATE * s;
      p->fx_adr[s] = base + CONTACT_FX;
      p->fy_adr[s] = base + CONTACT_FY;
      p->fxs_adr[s] = base + CONTACT_FXS;
      p->dfy_adr[s] = base + CONTACT_DFY_DY;
      p->w0[s] = 2 * v0[s];
      if (p->site[s] < 0 || v0[s] <= 0) return -1;
    }
    p->nsite = n;
    return 0;
  }
  return 0;
}

static void bdf2_destroy(mjData* d, int instance) {
  Bdf2* p = (Bdf2*)d->plugin_data[instance];
  if (p) {
    if (p->library) dlclose(p->library);
    free(p->buffer);
    free(p->piv);
    free(p->iw);
    free(p->w);
    free(p);
  }
  d->plugin_data[instance] = 0;
}

// The work arrays of the step (see Bdf2); 0 on success.
static int bdf2_allocate(const mjModel* m, Bdf2* p) {
  int nx = bdf2_nx(m), nv = m->nv, na = m->na;
  int sizes[11] = {nx, nx, nv * nx, na, nv * nv, nv, p->nsite * nv, 3 * nv, nv * nv,
                   p->nsite * nv, p->nsite * nv};
  int total = 0;
  for (int i = 0; i < 11; i++) total += sizes[i];
  p->buffer = (mjtNum*)calloc(total + 1, sizeof(mjtNum));
  p->piv = (int*)calloc(nv + 1, sizeof(int));
  if (!p->buffer || !p->piv) return -1;
  mjtNum** arrays[11] = {&p->r, &p->dy, &p->R, &p->D, &p->M, &p->b, &p->jx, &p->jacp, &p->A,
                         &p->jy, &p->wx};
  mjtNum* next = p->buffer;
  for (int i = 0; i < 11; i++) {
    *arrays[i] = next;
    next += sizes[i];
  }
  return 0;
}

static int bdf2_init(const mjModel* m, mjData* d, int instance) {
  if (bdf2_check_model(m, instance)) return -1;
  mjtNum nu;
  if (cg_read_number(m, instance, BDF2_NAME, "excitations", &nu)) return -1;
  const char* path = mj_getPluginConfig(m, instance, "library");
  if (!path || !path[0]) {
    mju_warning(BDF2_NAME " (plugin instance %d): missing config 'library'", instance);
    return -1;
  }
  Bdf2* p = (Bdf2*)calloc(1, sizeof(Bdf2));
  if (!p) return -1;
  d->plugin_data[instance] = (uintptr_t)p;
  p->nu = (int)nu;
  p->library = dlopen(path, RTLD_NOW | RTLD_LOCAL);
  cg_work work = NULL;
  if (p->library) {
    p->derivatives = (cg_derivatives)dlsym(p->library, "bdf2_derivatives");
    work = (cg_work)dlsym(p->library, "bdf2_derivatives_work");
  }
  if (!p->derivatives || !work || p->nu < 0 || p->nu > m->nu) {
    mju_warning(BDF2_NAME " (plugin instance %d): cannot use the derivatives library "
                "'%s' (%s)", instance, path, p->library ? "no bdf2_derivatives" : dlerror());
    bdf2_destroy(d, instance);
    return -1;
  }
  if (bdf2_read_contact(m, instance, p)) {
    bdf2_destroy(d, instance);
    return -1;
  }
  cg_int sz_arg, sz_res, sz_iw, sz_w;
  work(&sz_arg, &sz_res, &sz_iw, &sz_w);
  p->iw = (cg_int*)calloc(sz_iw + 1, sizeof(cg_int));
  p->w = (double*)calloc(sz_w + 1, sizeof(double));
  if (!p->iw || !p->w || bdf2_allocate(m, p)) {
    bdf2_destroy(d, instance);
    return -1;
  }
  return 0;
}

static void bdf2_reset(const mjModel* m, mjtNum* plugin_state, void* plugin_data,
                       int instance) {
  mju_zero(plugin_state, bdf2_nstate(m, instance));
}

// Where the friction record lies in plugin_state (after the excitations).
static mjtNum* bdf2_record(const mjModel* m, mjData* d, int instance, const Bdf2* p) {
  return d->plugin_state + m->plugin_stateadr[instance] + 3 * bdf2_nx(m) + 1 + p->nu;
}

// At the forward pass (of every step, and of mj_forward): keep the state.  At
// the end state of a step, also write the friction that step applied into the
// contact's record (Fxs): the mean over the step consistent with its velocity
// update, v_{n+1} - v_n = h (w_prev mean_{n-1} + w_end a(y_{n+1}) + w_start
// a(y_n)), so mean_n = w_prev mean_{n-1} + w_end Fx(y_{n+1}) + w_start Fx(y_n)
// (the weights of bdf2_coefficients: a0/a2, b2/a2, b1/a2 at equal steps; BDF2's
// w/(1+2w), (1+w)/(1+2w), 0 where the step changes; 0, 1, 0 after a restart).
// The contact's compute, which runs first, has just evaluated Fx at this
// state; forwards repeated at the state give the same.
static void bdf2_compute(const mjModel* m, mjData* d, int instance, int capability_bit) {
  const Bdf2* p = (const Bdf2*)d->plugin_data[instance];
  int nx = bdf2_nx(m);
  mjtNum* start = d->plugin_state + m->plugin_stateadr[instance];
  mju_copy(start, d->qpos, m->nq);
  mju_copy(start + m->nq, d->qvel, m->nv);
  mju_copy(start + m->nq + m->nv, d->act, m->na);
  if (!p || !p->nsite || start[3 * nx] <= 0 ||
      memcmp(start, start + 2 * nx, nx * sizeof(mjtNum)) != 0) {
    return;                                 // not the end state of a BDF2 step
  }
  mjtNum* record = bdf2_record(m, d, instance, p);
  mjtNum *mean = record + 3, *mean_before = mean + BDF2_MAXSITES;
  const mjtNum* start_fx = mean_before + BDF2_MAXSITES;
  for (int s = 0; s < p->nsite; s++) {
    mean[s] = record[0] * mean_before[s] + record[1] * d->plugin_state[p->fx_adr[s]] +
              record[2] * start_fx[s];
    d->plugin_state[p->fxs_adr[s]] = mean[s];
  }
}

// LU factorization of A in place (row-major n x n, partial pivoting; the row
// swapped into row c at column c in piv[c]).
static void bdf2_factor(int n, mjtNum* A, int* piv) {
  for (int c = 0; c < n; c++) {
    int pr = c;
    for (int r = c + 1; r < n; r++) {
      if (mju_abs(A[r * n + c]) > mju_abs(A[pr * n + c])) pr = r;
    }
    piv[c] = pr;
    if (pr != c) {
      for (int j = 0; j < n; j++) {
        mjtNum t = A[c * n + j];
        A[c * n + j] = A[pr * n + j];
        A[pr * n + j] = t;
      }
    }
    for (int r = c + 1; r < n; r++) {
      mjtNum l = A[r * n + c] /= A[c * n + c];
      for (int j = c + 1; j < n; j++) A[r * n + j] -= l * A[c * n + j];
    }
  }
}

// x = A^-1 b in place, A factorized by bdf2_factor.
static void bdf2_backsolve(int n, const mjtNum* LU, const int* piv, mjtNum* b) {
  for (int c = 0; c < n; c++) {                 // the row swaps, in order
    mjtNum t = b[c];
    b[c] = b[piv[c]];
    b[piv[c]] = t;
  }
  for (int c = 0; c < n; c++) {
    for (int r = c + 1; r < n; r++) b[r] -= LU[r * n + c] * b[c];
  }
  for (int r = n - 1; r >= 0; r--) {
    mjtNum v = b[r];
    for (int j = r + 1; j < n; j++) v -= LU[r * n + j] * b[j];
    b[r] = v / LU[r * n + r];
  }
}

// The activations' increment of (I - ga D) da = r_a, D diagonal (its diagonal
// D, na): a division per activation.
static void bdf2_activations(const mjModel* m, const mjtNum* r, mjtNum ga, const mjtNum* D,
                             mjtNum* da) {
  const mjtNum* ra = r + m->nq + m->nv;
  for (int i = 0; i < m->na; i++) da[i] = ra[i] / (1 - ga * D[i]);
}

// The velocities' right-hand side b = M r_v - g R_q r_q - g R_a da (R nv x nx,
// column-major; M nv x nv), formed once per step (the friction's corrections
// add to the velocities afterwards).
static void bdf2_velocity_rhs(const mjModel* m, const mjtNum* r, mjtNum g, const mjtNum* R,
                              const mjtNum* M, const mjtNum* da, mjtNum* b) {
  int nq = m->nq, nv = m->nv, na = m->na;
  for (int i = 0; i < nv; i++) {
    b[i] = 0;
    for (int j = 0; j < nv; j++) b[i] += M[i * nv + j] * r[nq + j] - g * R[i + nv * j] * r[j];
    for (int j = 0; j < na; j++) b[i] -= g * R[i + nv * (nq + nv + j)] * da[j];
  }
}

// dv and dq of the step into dy: A dv = b, A = M + g R_v + g^2 R_q (factorized
// into p->A, p->piv), dq = r_q + g dv (R, M, b, r: p's work arrays).
static void bdf2_velocities(const mjModel* m, const Bdf2* p, mjtNum g, mjtNum* dy) {
  int nq = m->nq, nv = m->nv;
  const mjtNum *R = p->R, *M = p->M;
  mjtNum *A = p->A, *dv = dy + nq;
  for (int i = 0; i < nv; i++) {
    for (int j = 0; j < nv; j++) {
      A[i * nv + j] = M[i * nv + j] + g * R[i + nv * (nq + j)] + g * g * R[i + nv * j];
    }
  }
  bdf2_factor(nv, A, p->piv);
  mju_copy(dv, p->b, nv);
  bdf2_backsolve(nv, A, p->piv, dv);
  for (int i = 0; i < nq; i++) dy[i] = p->r[i] + g * dv[i];
}

// A contact site in the step: at the start its normal force fy (N), x velocity
// v (m/s), friction f (N) and the law's slopes in v (tangent, N s/m) and in Fy
// (dfdy = -mu tanh(v / 2 v0)); at the end of the tangent step its x velocity
// vb0 and normal force fyb0 (linear in the step), and how its x velocity moves
// with a friction correction c_t at site t (qx[t], m/s per N).
typedef struct {
  mjtNum fy, v, f, tangent, dfdy;
  mjtNum vb0, fyb0, qx[BDF2_MAXSITES];
} Bdf2Site;

// The friction residual of site s at correction x (N), the other sites' at c,
// and its slope dx: phi = x - (law at the step's end - the tangent step's linear
// friction there), law = -mu Fy_end tanh(vx_end / 2 v0), with Fy_end the
// tangent step's (at least 0).  The corrections move the normal force too
// (along the sites' height rows), but held here, phi rises in x: its slope is
// 1 + (mu Fy_end sech^2 / 2 v0 - |tangent|) qx[s] > 0, as the tangent is in the
// velocity system's matrix (|tangent| qx[s] < 1).  (Where the ground is steep,
// friction along x pushes into it and moves Fy_end by the order of itself:
// with Fy_end moving, phi fell there and the step ran away, at a 5 cm step's
// riser.)
static mjtNum bdf2_residual(const Bdf2* p, const Bdf2Site* site, int s, const mjtNum* c,
                            mjtNum x, mjtNum* dx) {
  const Bdf2Site* a = site + s;
  mjtNum vb = a->vb0;
  for (int t = 0; t < p->nsite; t++) vb += a->qx[t] * (t == s ? x : c[t]);
  mjtNum th = mju_tanh(vb / p->w0[s]), mu = p->mu[s], fyb = mju_max(a->fyb0, 0);
  mjtNum linear = a->f + a->tangent * (vb - a->v) + a->dfdy * (a->fyb0 - a->fy);
  *dx = 1 + (mu * fyb * (1 - th * th) / p->w0[s] + a->tangent) * a->qx[s];
  return x + mu * fyb * th + linear;
}

// Site s's correction with the others' held (c[s] in place): Newton's method
// on its residual, which rises with x, kept inside the bracket of the signs
// seen (bisection where a Newton step leaves it).  Returns how far c[s] moved.
static mjtNum bdf2_site_correction(const Bdf2* p, const Bdf2Site* site, int s, mjtNum* c,
                                   mjtNum tol) {
  mjtNum x = c[s], lo = -mjMAXVAL, hi = mjMAXVAL;
  for (int k = 0; k < BDF2_NEWTON_ITERATIONS; k++) {
    mjtNum dx, phi = bdf2_residual(p, site, s, c, x, &dx);
    if (mju_abs(phi) <= tol) break;
    if (phi > 0) hi = x; else lo = x;
    mjtNum next = dx > 0 ? x - phi / dx : x - phi;
    if (!(next > lo && next < hi)) {
      next = lo > -mjMAXVAL && hi < mjMAXVAL ? 0.5 * (lo + hi) : x - 2 * phi;
    }
    x = next;
  }
  mjtNum moved = mju_abs(x - c[s]);
  c[s] = x;
  return moved;
}

// The right-hand side r = c (y_n - y_{n-1}) + g F(y_n), with the activations'
// rows' own coefficients (ca, ga).
static void bdf2_rhs(const mjModel* m, const mjData* d, const mjtNum* start,
                     const mjtNum* previous, mjtNum c, mjtNum g, mjtNum ca, mjtNum ga,
                     mjtNum* r) {
  const mjtNum* f[3] = {start + m->nq, d->qacc, d->act_dot};       // F(y_n)
  int size[3] = {m->nv, m->nv, m->na};
  for (int part = 0, i = 0; part < 3; part++) {
    mjtNum cp = part == 2 ? ca : c, gp = part == 2 ? ga : g;
    for (int k = 0; k < size[part]; k++, i++) {
      r[i] = cp * (start[i] - previous[i]) + gp * f[part][k];
    }
  }
}

// The contact friction at the step's end (see the header): the tangent step
// p->dy corrected by a friction force c_s along x at each site in contact,
// found so that each site's friction at the step's end is the law's at its end
// velocity and the tangent step's normal force there (linear in the step,
// start Jacobians), sweeping the sites in turn until none moves.
static void bdf2_friction_correction(const mjModel* m, const mjData* d, const Bdf2* p,
                                     const mjtNum* start, mjtNum g) {
  int nq = m->nq, nv = m->nv, n = p->nsite;
  const mjtNum *dq = p->dy, *dv = p->dy + nq;
  Bdf2Site site[BDF2_MAXSITES];
  mjtNum c[BDF2_MAXSITES] = {0}, tol[BDF2_MAXSITES] = {0};
  int active[BDF2_MAXSITES] = {0}, nactive = 0;
  for (int s = 0; s < n; s++) {                 // the start's kinematics and forces
    Bdf2Site* a = site + s;
    const mjtNum* fy_slopes = d->plugin_state + p->dfy_adr[s];   // dy, dyd, ground
    mjtNum *jx = p->jx + s * nv, *jy = p->jy + s * nv;
    mj_jacSite(m, d, p->jacp, NULL, p->site[s]);
    mju_copy(jx, p->jacp, nv);                  // row x
    for (int i = 0; i < nv; i++) {              // height above the ground: z - slope x
      jy[i] = p->jacp[2 * nv + i] - fy_slopes[2] * p->jacp[i];
    }
    a->fy = d->plugin_state[p->fy_adr[s]];
    a->v = mju_dot(jx, start + nq, nv);
    mjtNum th = mju_tanh(a->v / p->w0[s]);
    a->f = -p->mu[s] * a->fy * th;              // the law -mu Fy tanh(v / 2 v0)
    a->tangent = -p->mu[s] * a->fy * (1 - th * th) / p->w0[s];
    a->dfdy = -p->mu[s] * th;
    a->vb0 = a->v + mju_dot(jx, dv, nv);
    a->fyb0 = a->fy + fy_slopes[0] * mju_dot(jy, dq, nv) + fy_slopes[1] * mju_dot(jy, dv, nv);
    mju_zero(a->qx, BDF2_MAXSITES);
    mjtNum load = mju_max(a->fy, a->fyb0), dx;
    if (load <= 0) continue;                    // off the ground through the step
    tol[s] = BDF2_SOLVE_TOL * p->mu[s] * load;
    if (mju_abs(bdf2_residual(p, site, s, c, 0, &dx)) > BDF2_FORCE_TOL * p->mu[s] * load) {
      active[s] = 1;
      nactive++;
    }
  }
  if (!nactive) return;
  for (int t = 0; t < n; t++) {                 // responses to a correction at t
    mjtNum* w = p->wx + t * nv;                 // A^-1 Jx_t'
    mju_copy(w, p->jx + t * nv, nv);
    bdf2_backsolve(nv, p->A, p->piv, w);
    for (int s = 0; s < n; s++) {               // dv = g w c_t
      site[s].qx[t] = g * mju_dot(p->jx + s * nv, w, nv);
    }
  }
  for (int sweep = 0; sweep < BDF2_SWEEPS; sweep++) {
    int moved = 0;
    for (int s = 0; s < n; s++) {
      if (active[s] && bdf2_site_correction(p, site, s, c, tol[s]) > tol[s]) moved = 1;
    }
    if (!moved || nactive == 1) break;
  }
  for (int s = 0; s < n; s++) {                 // not converged: the linear step there
    mjtNum dx;
    if (active[s] && !(mju_abs(bdf2_residual(p, site, s, c, c[s], &dx)) <= 1e3 * tol[s])) {
      c[s] = 0;
    }
  }
  mjtNum* dvw = p->dy + nq;                     // dv += g sum_t w_t c_t, dq = r_q + g dv
  for (int t = 0; t < n; t++) mju_addToScl(dvw, p->wx + t * nv, g * c[t], nv);
  for (int i = 0; i < nq; i++) p->dy[i] = p->r[i] + g * dvw[i];
}

// The step's coefficients for a step h after one h / w long (w = 0: a start):
// (I - g J) dy = c (y_n - y_{n-1}) + gf F(y_n), and the friction record's
// weights wr (of the last step's mean, of Fx at the step's end and at its
// start).  A start: linearly implicit Euler.  Equal steps: the blend
// (1 - B) BDF2 + B trapezoid, B = BDF2_BLEND: a2 y_{n+1} + a1 y_n + a0 y_{n-1}
// = h (b2 F_{n+1} + b1 F_n), a2 = 3/2 - B/2, a0 = (1 - B)/2, b2 = 1 - B/2,
// b1 = B/2.  Otherwise variable-step BDF2.
static void bdf2_coefficients(mjtNum h, mjtNum w, mjtNum* g, mjtNum* c, mjtNum* gf,
                              mjtNum wr[3]) {
  if (w <= 0) {
    *g = *gf = h;
    *c = 0;
    wr[0] = 0, wr[1] = 1, wr[2] = 0;
  } else if (w == 1) {
    mjtNum a2 = 1.5 - 0.5 * BDF2_BLEND, a0 = 0.5 * (1 - BDF2_BLEND);
    mjtNum b2 = 1 - 0.5 * BDF2_BLEND, b1 = 0.5 * BDF2_BLEND;
    *g = h * b2 / a2;
    *c = a0 / a2;
    *gf = h / a2;
    wr[0] = a0 / a2, wr[1] = b2 / a2, wr[2] = b1 / a2;
  } else {
    *g = *gf = h * (1 + w) / (1 + 2 * w);
    *c = w * w / (1 + 2 * w);
    wr[0] = w / (1 + 2 * w), wr[1] = (1 + w) / (1 + 2 * w), wr[2] = 0;
  }
}

// After MuJoCo's Euler step: replace its qpos, qvel and act by the BDF2 step.
static void bdf2_advance(const mjModel* m, mjData* d, int instance) {
  const Bdf2* p = (const Bdf2*)d->plugin_data[instance];
  if (!p) return;
  if (m->opt.integrator != mjINT_EULER) {
    mju_error(BDF2_NAME ": the BDF2 step replaces MuJoCo's Euler step; set "
              "opt.integrator to Euler (crutchenv.load_model(..., second_order=True) does)");
    return;
  }
  int nq = m->nq, nv = m->nv, nx = bdf2_nx(m);
  mjtNum* start = d->plugin_state + m->plugin_stateadr[instance];
  mjtNum *previous = start + nx, *written = start + 2 * nx, *h_prev = start + 3 * nx;
  mjtNum* u_prev = start + 3 * nx + 1;
  mjtNum h = m->opt.timestep, w = *h_prev > 0 ? h / *h_prev : 0;
  int restart = w <= 0 || w > BDF2_MAX_RATIO ||
                memcmp(start, written, nx * sizeof(mjtNum)) != 0;
  // (I - g J) dy = c (y_n - y_{n-1}) + gf F(y_n), the record's weights wr
  mjtNum g, c, gf, wr[3];
  bdf2_coefficients(h, restart ? 0 : w, &g, &c, &gf, wr);
  // new excitations: act_dot jumps, and the two-step methods across the kink
  // are first order in h; the activations take the Euler step there
  int kink = !restart && memcmp(u_prev, d->ctrl, p->nu * sizeof(mjtNum)) != 0;
  mjtNum ga = kink ? h : g, ca = kink ? 0 : c, gfa = kink ? h : gf;

  mjtNum *r = p->r, *dy = p->dy;
  bdf2_rhs(m, d, start, previous, c, gf, ca, gfa, r);
  const double* arg[3] = {start, d->qacc, d->ctrl};
  double* res[2] = {p->R, p->D};
  p->derivatives(arg, res, p->iw, p->w, 0);
  mj_fullM(m, d, p->M);                     // the start's: nothing recomputed it yet
  bdf2_activations(m, r, ga, p->D, dy + nq + nv);
  bdf2_velocity_rhs(m, r, g, p->R, p->M, dy + nq + nv, p->b);
  bdf2_velocities(m, p, g, dy);             // the friction's tangents in R_v
  if (p->nsite) bdf2_friction_correction(m, d, p, start, g);

  if (p->nsite) {                           // the friction record's weights
    mjtNum* record = bdf2_record(m, d, instance, p);
    mju_copy(record, wr, 3);
    mju_copy(record + 3 + BDF2_MAXSITES, record + 3, BDF2_MAXSITES);    // mean -> before
    for (int s = 0; s < p->nsite; s++) {                          // the start's Fx
      record[3 + 2 * BDF2_MAXSITES + s] = d->plugin_state[p->fx_adr[s]];
    }
  }
  mju_copy(previous, start, nx);
  for (int i = 0; i < nx; i++) written[i] = start[i] + dy[i];
  mju_copy(d->qpos, written, nq);
  mju_copy(d->qvel, written + nq, nv);
  mju_copy(d->act, written + nq + nv, m->na);
  *h_prev = h;
  mju_copy(u_prev, d->ctrl, p->nu);
}

void crutchgait_register_bdf2(void) {
  mjpPlugin plugin;
  mjp_defaultPlugin(&plugin);
  plugin.name = BDF2_NAME;
  plugin.capabilityflags |= mjPLUGIN_PASSIVE;     // compute: keeps the start; no force
  plugin.nattribute = BDF2_NATTR;
  plugin.attributes = bdf2_attributes;
  plugin.nstate = bdf2_nstate;
  plugin.init = bdf2_init;
  plugin.destroy = bdf2_destroy;
  plugin.reset = bdf2_reset;
  plugin.compute = bdf2_compute;
  plugin.advance = bdf2_advance;
  mjp_registerPlugin(&plugin);
}
