/* fdo-pin native loop: a whole closed-loop run (or a segment of one) in one call.
 *
 * Per control sample k (t_k = k dt), exactly as fdo_pin.sim.simulate's Python loop does it:
 *   1. measure: q + noise, q_dot + noise, q quantized (round half to even, as numpy); with a drive,
 *      the rotor's theta, theta_dot on flexible joints with the encoder on the rotor, then
 *      drive_measure (feedback period, encoder counts, differenced and filtered velocity); a NaN or
 *      Inf measurement stops the run (FDO_FAULT_MEASUREMENT, detail = joint);
 *   2. control: the generated controller step; a non-zero status stops the run
 *      (FDO_FAULT_STEP, detail = status) and its torque is never applied;
 *   3. record q, q_dot, tau, diagnostics and the lumped disturbance
 *      T_d = qdd_true(q, v, tau - d(t_k) - D(v)) - qdd_nominal(q, v, tau);
 *   4. plant: `substeps` steps of h = dt / substeps (under imex more where a joint reverses:
 *      reversal_substeps) with tau held (the ideal drive) or with the
 *      torque the drive delivers over each substep (drive_torque: latency, current loop, torque
 *      noise), external torque d sampled at each substep's start; scheme 0 (imex): the rigid body
 *      explicit and friction implicit (imex_step); scheme 1 (explicit): classical RK4 with friction.
 *      Flexible joints (Spong's model) add the rotors to the state: rows P = (q, theta),
 *      V = (q_dot, theta_dot); the spring s = K (theta - q) + D (theta_dot - q_dot) drives the link,
 *      B theta_dd = tau - s - F(theta_dot) the rotor, and the joint's friction is on the rotor.
 * qdd_true at t_k is the first stage's acceleration (minus M^-1 D(v) in the IMEX scheme).
 * See fdo_pin/sim/plant.py for the schemes and their error bound; fdo_pin/sim/native.py for the glue.
 * drive_measure and drive_torque mirror fdo_pin/sim/drive.py (Drive.measure, Drive.substep_torques)
 * operation for operation; that module is the description of the drive.
 *
 * Reentrant and allocation-free: no global state; every work array is a fixed-size array on the stack
 * of fdo_native_run; what lasts from one segment to the next (plant and controller state, the drive's
 * state, its commands in flight, the rotors, the last period's friction velocities) is in caller-owned arrays.
 */
#include <math.h>
#include <string.h>
#include "native_glue.h"

#define N FDO_N
/* NEWTON_*, LINE_SEARCH_HALVINGS, MIN_NEWTON_FRACTION, MAJORIZED_EXTRAPOLATIONS, IMEX_GAMMA: fdo_pin.sim.plant's
 * constants, written into native_glue.h so that the two loops cannot drift apart */

enum { FDO_FAULT_NONE = 0, FDO_FAULT_MEASUREMENT = 1, FDO_FAULT_STEP = 2, FDO_FAULT_TORQUE = 3,
       FDO_FAULT_FRICTION = 4 };


typedef struct {
  int steps, substeps, scheme, has_friction, edge_count;
  double dt, quantum, smoothing;
  const double *q_ref, *v_ref, *a_ref; /* [steps][N] */
  const double *noise;                 /* [steps][2][N] or NULL */
  const double *edge_times;            /* [edge_count], edge_times[0] = -inf */
  const double *edge_torques;          /* [edge_count][N] */
  const double *viscous, *coulomb;     /* [N]: the friction on the links (0 on flexible joints) */
  const double *plant;                 /* true-model parameters */
  const double *params;                /* controller parameters */
  double *q, *v, *state;               /* in/out: plant state and controller state at sample `next` */
  double *rec_q, *rec_v, *rec_tau, *rec_td, *rec_diagnostics; /* [steps][N], [steps][FDO_DIAGNOSTICS_SIZE] */
  int next;                            /* in/out: the next sample to run */
  int fault, fault_detail;             /* out */
  /* the drive (fdo_pin.sim.drive.DriveInputs); drive_on = 0 is the ideal drive: nothing below is read */
  int drive_on, feedback_every, difference, delay_samples, ring_size, flexible_on, encoder_on_rotor;
  double filter_gain, delay_fraction, lag_rate;
  const double *drive_quantum;         /* [N] encoder count, 0 = none */
  const double *torque_noise;          /* [steps][N] or NULL */
  const double *stiffness, *damping, *inverse_rotor; /* [N] K, D, 1/B; 0 on rigid joints */
  const double *rotor_mass;            /* [N] B, 1 on rigid joints */
  const double *rotor_viscous, *rotor_coulomb; /* [N] the friction on the rotors (0 on rigid joints) */
  double *drive_state;                 /* in/out [5][N]: held q, held v, previous count, filtered v, delivered */
  double *commands;                    /* in/out [ring_size][N]: the commands in flight */
  double *rotor;                       /* in/out [2][N]: theta, theta_dot (0 on rigid joints) */
  /* fdo_pin.sim.plant.ReversalSubsteps (imex only; reversal_on = 0: `substeps` in every period) */
  int reversal_on;
  const double *reversal_viscous, *reversal_coulomb; /* [N] */
  double *reversal_previous;           /* in/out [N]: the friction velocity at the last period's start */
} fdo_run;

typedef struct {
  const double *viscous, *coulomb;
  double smoothing;
} friction_law; /* D(v) = eta v + mu tanh(v / v_s) */

typedef struct {
  const casadi_real *arg[FDO_PLANT_SZ_ARG];
  casadi_real *res[FDO_PLANT_SZ_RES];
  casadi_int iw[FDO_PLANT_SZ_IW];
  casadi_real w[FDO_PLANT_SZ_W];
} plant_work;

/* tanh y through one exp (one expm1 for |y| < 0.625, where 1 - 2 / (e^2|y| + 1) would cancel), and 1 for
 * |y| >= 19.1, where tanh rounds to 1: within 2.1 ulp of the exact value (as libm's tanh; measured on
 * 6e6 points of [-30, 30] and every binade down to 2^-1074), NaN for NaN, +-1 for +-inf. */
static double tanh_by_exp(double y) {
  double a = fabs(y), t;
  if (a >= 19.1) t = 1.0;
  else if (a >= 0.625) t = 1.0 - 2.0 / (exp(2.0 * a) + 1.0);
  else {
    double e = expm1(-2.0 * a);
    t = -e / (2.0 + e);
  }
  return copysign(t, y);
}

static void friction_torque(const friction_law *f, const double *v, double *out) {
  for (int i = 0; i < N; ++i) out[i] = f->viscous[i] * v[i] + f->coulomb[i] * tanh_by_exp(v[i] / f->smoothing);
}

typedef struct {
  double trig[2 * N]; /* cos q, sin q: every generated function of q reads them from here */
  double M[N * N];    /* the true M(q), column-major from CasADi (symmetric) */
} configuration;

static void trigonometry(const double *q, double *trig) {
  for (int i = 0; i < N; ++i) { /* one sincos: q is read once (trig might alias it, for all gcc knows) */
    double angle = q[i];
    trig[i] = cos(angle);
    trig[N + i] = sin(angle);
  }
}

/* cos q, sin q from those of a nearby q_from (trig_from; trig may alias it) by angle addition with
 * d = q - q_from (exact where |d| <= |q_from| / 2, else within 2^-58 rad):
 *   cos q = cos q_from cos d - sin q_from sin d,  sin q = sin q_from cos d + cos q_from sin d,
 * cos d and sin d by their Taylor series through d^6 and d^7: where |d| <= ANGLE_SERIES_BOUND = 2^-5 the
 * remainders, below d^8 / 8! < 2.3e-17, are under half an ulp of 1, and each value is within 2.1 * 2^-53
 * of the exact one (measured on 4e6 points; sincos: half an ulp); above the bound, sincos. */
#define ANGLE_SERIES_BOUND 0.03125
static void trigonometry_near(const double *q, const double *q_from, const double *trig_from, double *trig) {
  for (int i = 0; i < N; ++i) {
    double angle = q[i], d = angle - q_from[i], c0 = trig_from[i], s0 = trig_from[N + i];
    if (fabs(d) <= ANGLE_SERIES_BOUND) {
      double d2 = d * d;
      double cd = 1.0 - d2 * (1.0 / 2.0 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0)));
      double sd = d - d * d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 * (1.0 / 5040.0)));
      trig[i] = c0 * cd - s0 * sd;
      trig[N + i] = s0 * cd + c0 * sd;
    } else {
      trig[i] = cos(angle);
      trig[N + i] = sin(angle);
    }
  }
}

/* What every evaluation at the configuration q shares: its sines and cosines, and M(q); the sines and
 * cosines from those of a nearby configuration (q_from, its trig_from) when it is given, else by sincos. */
static void configure(const fdo_run *r, plant_work *pw, const double *q, const double *q_from,
                      const double *trig_from, configuration *c) {
  if (q_from) trigonometry_near(q, q_from, trig_from, c->trig);
  else trigonometry(q, c->trig);
  pw->arg[0] = q; pw->arg[1] = c->trig; pw->arg[2] = r->plant;
  pw->res[0] = c->M;
  FDO_PLANT_M(pw->arg, pw->res, pw->iw, pw->w, 0);
}

/* The accelerations of the state's `rows` rows, P = (q[, theta]), V = (v[, theta_dot]), into A:
 * the links q_dd = M^-1 (link torque - [D(v)] - C v - G) on the true model, whose link torque is
 * torque - d on rigid joints and s - d on flexible ones (s = K (theta - q) + D (theta_dot - q_dot));
 * trig = (cos q, sin q) and M = M(q) of P's links (M NULL: FDO_PLANT_FORWARD, which needs none);
 * with rows = 2 the rotors theta_dd = (torque - s - [F(theta_dot)]) / B (PinocchioPlant._rates). */
static void acceleration(const fdo_run *r, plant_work *pw, const double *P, const double *V, int rows,
                         const double *torque, const double *d, int with_friction, const double *trig,
                         const double *M, double *A) {
  double applied[N], friction[N];
  for (int i = 0; i < N; ++i) applied[i] = torque[i] - d[i];
  if (rows == 2) {
    const friction_law rotor = {r->rotor_viscous, r->rotor_coulomb, r->smoothing};
    if (with_friction) friction_torque(&rotor, V + N, friction);
    for (int i = 0; i < N; ++i) {
      double spring = r->stiffness[i] * (P[N + i] - P[i]) + r->damping[i] * (V[N + i] - V[i]);
      double on_rotor = torque[i] - spring;
      if (with_friction) on_rotor -= friction[i];
      A[N + i] = r->inverse_rotor[i] * on_rotor;
      if (r->inverse_rotor[i] > 0.0) applied[i] = spring - d[i];
    }
  }
  if (with_friction) {
    const friction_law link = {r->viscous, r->coulomb, r->smoothing};
    friction_torque(&link, V, friction);
    for (int i = 0; i < N; ++i) applied[i] -= friction[i];
  }
  pw->arg[0] = P; pw->arg[1] = trig; pw->arg[2] = V; pw->arg[3] = applied; pw->arg[4] = r->plant; pw->arg[5] = M;
  pw->res[0] = A;
  if (M) FDO_PLANT_DDQ(pw->arg, pw->res, pw->iw, pw->w, 0);
  else FDO_PLANT_FORWARD(pw->arg, pw->res, pw->iw, pw->w, 0);
}

/* One RK4 step of h in place on the state's rows; the first stage's accelerations (at the start) go to a1.
 * The later stages' sines and cosines come from the start's by angle addition (trigonometry_near). */
static void rk4(const fdo_run *r, plant_work *pw, double *P, double *V, int rows, const double *torque,
                const double *d, double h, double *a1) {
  double a2[2 * N], a3[2 * N], a4[2 * N], P2[2 * N], V2[2 * N], P3[2 * N], V3[2 * N], P4[2 * N], V4[2 * N];
  double trig[2 * N], trig_stage[2 * N];
  int count = rows * N;
  trigonometry(P, trig);
  acceleration(r, pw, P, V, rows, torque, d, 1, trig, NULL, a1);
  for (int i = 0; i < count; ++i) { P2[i] = P[i] + 0.5 * h * V[i]; V2[i] = V[i] + 0.5 * h * a1[i]; }
  trigonometry_near(P2, P, trig, trig_stage);
  acceleration(r, pw, P2, V2, rows, torque, d, 1, trig_stage, NULL, a2);
  for (int i = 0; i < count; ++i) { P3[i] = P[i] + 0.5 * h * V2[i]; V3[i] = V[i] + 0.5 * h * a2[i]; }
  trigonometry_near(P3, P, trig, trig_stage);
  acceleration(r, pw, P3, V3, rows, torque, d, 1, trig_stage, NULL, a3);
  for (int i = 0; i < count; ++i) { P4[i] = P[i] + h * V3[i]; V4[i] = V[i] + h * a3[i]; }
  trigonometry_near(P4, P, trig, trig_stage);
  acceleration(r, pw, P4, V4, rows, torque, d, 1, trig_stage, NULL, a4);
  for (int i = 0; i < count; ++i) {
    P[i] += h / 6.0 * (V[i] + 2.0 * (V2[i] + V3[i]) + V4[i]);
    V[i] += h / 6.0 * (a1[i] + 2.0 * (a2[i] + a3[i]) + a4[i]);
  }
}

/* The generated tree factorization J = L' D L of a symmetric positive definite J (row-major or column-major:
 * it is symmetric) with the mass matrix's sparsity into factor (FDO_PLANT_FACTOR), and the solve of
 * J x = b in place with it (FDO_PLANT_APPLY); spd_solve does both. */
static void spd_factor(plant_work *pw, const double *J, double *factor) {
  pw->arg[0] = J;
  pw->res[0] = factor;
  FDO_PLANT_FACTOR(pw->arg, pw->res, pw->iw, pw->w, 0);
}

static void spd_apply(plant_work *pw, const double *factor, double *b) {
  double x[N];
  pw->arg[0] = factor; pw->arg[1] = b;
  pw->res[0] = x;
  FDO_PLANT_APPLY(pw->arg, pw->res, pw->iw, pw->w, 0);
  memcpy(b, x, sizeof x);
}

static void spd_solve(plant_work *pw, const double *J, double *b) {
  double factor[FDO_PLANT_FACTOR_SIZE];
  spd_factor(pw, J, factor);
  spd_apply(pw, factor, b);
}

/* F(x) = M (x - v) + h D(x) into out, tanh(x_i / v_s) into slope_tanh; returns |F|. */
static double friction_residual(const friction_law *r, const double *M, const double *v, const double *x, double h,
                                double *out, double *slope_tanh) {
  double dx[N], slope[N], norm = 0.0; /* locals: the outputs might alias the inputs, for all gcc knows */
  for (int j = 0; j < N; ++j) { dx[j] = x[j] - v[j]; slope[j] = tanh_by_exp(x[j] / r->smoothing); }
  for (int i = 0; i < N; ++i) {
    double s = h * (r->viscous[i] * x[i] + r->coulomb[i] * slope[i]);
    for (int j = 0; j < N; ++j) s += M[i * N + j] * dx[j];
    out[i] = s;
    norm += s * s;
  }
  memcpy(slope_tanh, slope, sizeof slope);
  return sqrt(norm);
}

/* The convex potential whose gradient is F: 1/2 (x-v)' M (x-v) + h sum(eta x^2/2 + mu v_s logcosh(x/v_s)). */
static double friction_potential(const friction_law *r, const double *M, const double *v, const double *x, double h) {
  double total = 0.0;
  for (int i = 0; i < N; ++i) {
    double s = 0.0, y = fabs(x[i] / r->smoothing);
    for (int j = 0; j < N; ++j) s += M[i * N + j] * (x[j] - v[j]);
    total += 0.5 * (x[i] - v[i]) * s
             + h * (0.5 * r->viscous[i] * x[i] * x[i] + r->coulomb[i] * r->smoothing * (y + log1p(exp(-2.0 * y)) - log(2.0)));
  }
  return total;
}

/* A majorize-minimize step on the potential from x (fdo_pin.sim.plant._majorized_step): the minimiser m of
 * the quadratic majorizer with curvatures w_i = eta_i + mu_i tanh(x_i / v_s) / x_i, (M + h diag(w)) m = M v,
 * then x + 2^k (m - x) while the potential falls; x becomes the best point. Returns 0 if the potential
 * did not fall below its value at x in floating point (x is then the minimiser to its rounding; x kept). */
static int majorized_step(const friction_law *r, plant_work *pw, const double *M, const double *v, double *x,
                          double h) {
  double J[N * N], minimiser[N], trial[N];
  memcpy(J, M, sizeof J);
  for (int i = 0; i < N; ++i) {
    double y = x[i] / r->smoothing, ratio = y != 0.0 ? tanh_by_exp(y) / y : 1.0, s = 0.0;
    J[i * N + i] += h * (r->viscous[i] + r->coulomb[i] / r->smoothing * ratio);
    for (int j = 0; j < N; ++j) s += M[i * N + j] * v[j];
    minimiser[i] = s;
  }
  spd_solve(pw, J, minimiser);
  double value = friction_potential(r, M, v, minimiser, h), factor = 2.0;
  double start = friction_potential(r, M, v, x, h);
  double best[N];
  memcpy(best, minimiser, sizeof best);
  for (int k = 1; k <= MAJORIZED_EXTRAPOLATIONS; ++k, factor *= 2.0) {
    for (int i = 0; i < N; ++i) trial[i] = x[i] + factor * (minimiser[i] - x[i]);
    double trial_value = friction_potential(r, M, v, trial, h);
    if (!(trial_value < value)) break;
    value = trial_value;
    memcpy(best, trial, sizeof best);
  }
  if (!(value < start)) return 0;
  memcpy(x, best, sizeof best);
  return 1;
}

/* Backward-Euler friction step: v <- x with M (x - v) + h D(x) = 0 (fdo_pin.sim.plant.implicit_friction).
 * After a full Newton step near the root (chord), the tolerance test first takes the chord step, with that
 * step's factorization of J; if it is above the tolerance, Newton goes on from x. */
static int implicit_friction(const friction_law *r, plant_work *pw, const double *M, double *v, double h) {
  double x[N], residual[N], t[N], step[N], J[N * N], trial[N], trial_residual[N], trial_t[N];
  double factor[FDO_PLANT_FACTOR_SIZE];
  int chord = 0;
  for (int i = 0; i < N; ++i) { /* the decoupled stick-slip solution (v_s -> 0, diagonal M) as the start */
    double stop = h * r->coulomb[i] / M[i * N + i], speed = fabs(v[i]) > stop ? fabs(v[i]) - stop : 0.0;
    x[i] = copysign(speed, v[i]) / (1.0 + h * r->viscous[i] / M[i * N + i]);
  }
  double norm = friction_residual(r, M, v, x, h, residual, t), tolerance = 0.0;
  for (int i = 0; i < N; ++i) tolerance = fabs(v[i]) > tolerance ? fabs(v[i]) : tolerance; /* fmax, inline */
  tolerance = NEWTON_TOLERANCE * fmax(1.0, tolerance);
  for (int iteration = 0; iteration < NEWTON_MAX_ITERATIONS; ++iteration) {
    if (chord) {
      double largest = 0.0;
      int finite = 1;
      for (int i = 0; i < N; ++i) step[i] = -residual[i];
      spd_apply(pw, factor, step);
      for (int i = 0; i < N; ++i) {
        finite = finite && isfinite(step[i]);
        largest = fabs(step[i]) > largest ? fabs(step[i]) : largest;
      }
      if (finite && largest <= tolerance) { /* else Newton goes on (and meets a non-finite step) */
        for (int i = 0; i < N; ++i) v[i] = x[i] + step[i];
        return 0;
      }
      chord = 0;
    }
    memcpy(J, M, sizeof J);
    for (int i = 0; i < N; ++i) {
      J[i * N + i] += h * (r->viscous[i] + r->coulomb[i] / r->smoothing * (1.0 - t[i] * t[i]));
      step[i] = -residual[i];
    }
    spd_factor(pw, J, factor);
    spd_apply(pw, factor, step);
    double largest = 0.0, slope = 0.0;
    for (int i = 0; i < N; ++i) {
      if (!isfinite(step[i])) return 1; /* a non-finite velocity or mass matrix: no iteration can mend it */
      largest = fabs(step[i]) > largest ? fabs(step[i]) : largest;
      slope += residual[i] * step[i];
    }
    if (largest <= tolerance) { /* converged: take the step (a line search would only see rounding) */
      for (int i = 0; i < N; ++i) v[i] = x[i] + step[i];
      return 0;
    }
    int far = largest > r->smoothing; /* far: the potential decides; near: the residual norm does */
    double alpha = 1.0, trial_norm = 0.0, potential = far ? friction_potential(r, M, v, x, h) : 0.0;
    for (int halving = 0; halving < LINE_SEARCH_HALVINGS; ++halving) {
      for (int i = 0; i < N; ++i) trial[i] = x[i] + alpha * step[i];
      trial_norm = friction_residual(r, M, v, trial, h, trial_residual, trial_t);
      if (far ? friction_potential(r, M, v, trial, h) <= potential + 1e-4 * alpha * slope
              : trial_norm <= (1.0 - 1e-4 * alpha) * norm) break;
      alpha *= 0.5;
    }
    if (alpha < MIN_NEWTON_FRACTION) { /* the linearization is poor (saturated tanh): a majorized step descends */
      if (!majorized_step(r, pw, M, v, x, h)) { memcpy(v, x, sizeof x); return 0; } /* x: the minimiser to rounding */
      norm = friction_residual(r, M, v, x, h, residual, t);
      continue;
    }
    memcpy(x, trial, sizeof x);
    memcpy(residual, trial_residual, sizeof residual);
    memcpy(t, trial_t, sizeof t);
    norm = trial_norm;
    chord = alpha == 1.0 && !far;
  }
  return 1;
}

/* One IMEX step of h in place on the state's rows (ARS(2,2,2), Ascher, Ruuth & Spiteri 1997;
 * fdo_pin.sim.plant): the rigid body (and springs) explicitly, friction implicitly, g = 1 - 1/sqrt(2),
 * e = 1 - 1/(2g):
 *   A1 = a(P, V)                                   (a: accelerations without friction)
 *   P2 = P + g h V,          V2 = V + g h A1 - g h M(P2)^-1 D(V2),   G2 = (V2 - V - g h A1) / (g h)
 *   A2 = a(P2, V2)
 *   P3 = P + h (e V + (1-e) V2),  V3 = V + h (e A1 + (1-e) A2) + h (1-g) G2 - g h M(P3)^-1 D(V3)
 *   P <- P3, V <- V3.  M is the links' M(q) on the link row, the rotors' diag(B) (rotor_mass) on the
 * rotor row. P's configuration is given (the previous step's end, or the period's q_k); the first stage's
 * accelerations go to a1, P3's (q_new's) configuration to end (which may be start: it is read first). P2's
 * sines and cosines come from P's by angle addition (trigonometry_near), P3's too unless exact_end (sincos:
 * the period's last step, so that the rounding of the additions does not carry from one period to the next). */
static int imex_step(const fdo_run *r, plant_work *pw, double *P, double *V, int rows, const double *rotor_mass,
                     const double *torque, const double *d, double h, const configuration *start, double *a1,
                     configuration *end, int exact_end) {
  const double g = IMEX_GAMMA, e = 1.0 - 1.0 / (2.0 * IMEX_GAMMA);
  const friction_law link = {r->viscous, r->coulomb, r->smoothing}, rotor = {r->rotor_viscous, r->rotor_coulomb, r->smoothing};
  double P2[2 * N], V2[2 * N], rhs[2 * N], a2[2 * N], q_start[N];
  configuration middle;
  int count = rows * N;
  acceleration(r, pw, P, V, rows, torque, d, 0, start->trig, start->M, a1);
  for (int i = 0; i < count; ++i) { P2[i] = P[i] + g * h * V[i]; rhs[i] = V[i] + g * h * a1[i]; }
  memcpy(V2, rhs, count * sizeof(double));
  memcpy(q_start, P, sizeof q_start);
  configure(r, pw, P2, q_start, start->trig, &middle);
  if (implicit_friction(&link, pw, middle.M, V2, g * h)) return 1;
  if (rows == 2 && implicit_friction(&rotor, pw, rotor_mass, V2 + N, g * h)) return 1;
  acceleration(r, pw, P2, V2, rows, torque, d, 0, middle.trig, middle.M, a2);
  for (int i = 0; i < count; ++i) {
    double g2 = (V2[i] - rhs[i]) / (g * h);
    P[i] += h * (e * V[i] + (1.0 - e) * V2[i]);
    V[i] += h * (e * a1[i] + (1.0 - e) * a2[i] + (1.0 - g) * g2);
  }
  configure(r, pw, P, exact_end ? NULL : q_start, start->trig, end);
  if (implicit_friction(&link, pw, end->M, V, g * h)) return 1;
  return rows == 2 && implicit_friction(&rotor, pw, rotor_mass, V + N, g * h);
}

/* Drive.measure (fdo_pin.sim.drive) in place on the sensed qm, vm (noise added): at a refresh, the
 * encoder count and the velocity (measured or differenced, filtered); held in between. */
static void drive_measure(fdo_run *r, int k, double *qm, double *vm) {
  double *held_q = r->drive_state, *held_v = held_q + N, *previous = held_q + 2 * N, *filtered = held_q + 3 * N;
  if (k % r->feedback_every == 0) {
    for (int i = 0; i < N; ++i) {
      double quantum = r->drive_quantum[i];
      double count = quantum > 0 ? nearbyint(qm[i] / quantum) * quantum : qm[i];
      if (k == 0) { /* the filter starts at the first sample's velocity (v0 when differenced) */
        if (!r->difference) filtered[i] = vm[i];
      } else {
        double raw = r->difference ? (count - previous[i]) / (r->feedback_every * r->dt) : vm[i];
        filtered[i] = filtered[i] + r->filter_gain * (raw - filtered[i]);
      }
      previous[i] = count;
      held_q[i] = count;
      held_v[i] = filtered[i];
    }
  }
  memcpy(qm, held_q, N * sizeof(double));
  memcpy(vm, held_v, N * sizeof(double));
}

/* Drive.substep_torques for substep j of sample k (its command already in the ring): the mean torque
 * delivered over [j h, (j+1) h] into out. The command of sample k - delay - 1 acts until delay_fraction,
 * then sample k - delay's (zero before the first); through the current loop's exact first-order lag;
 * plus the torque noise of sample k. */
static void drive_torque(fdo_run *r, int k, int j, double h, const double *zero, double *out) {
  int early_sample = k - r->delay_samples - 1, late_sample = k - r->delay_samples;
  const double *early = early_sample >= 0 ? r->commands + (size_t)(early_sample % r->ring_size) * N : zero;
  const double *late = late_sample >= 0 ? r->commands + (size_t)(late_sample % r->ring_size) * N : zero;
  double start = j * h, stop = (j + 1) * h, lengths[2];
  const double *values[2];
  int pieces = 0;
  if (r->delay_fraction > start) { lengths[pieces] = fmin(r->delay_fraction, stop) - start; values[pieces++] = early; }
  if (r->delay_fraction < stop) { lengths[pieces] = stop - fmax(r->delay_fraction, start); values[pieces++] = late; }
  double *delivered = r->drive_state + 4 * N, rate = r->lag_rate;
  for (int i = 0; i < N; ++i) {
    if (rate == 0) {
      out[i] = pieces == 1 ? values[0][i] : (lengths[0] * values[0][i] + lengths[1] * values[1][i]) / h;
    } else {
      double total = 0.0;
      for (int p = 0; p < pieces; ++p) {
        double decay = exp(-rate * lengths[p]), value = values[p][i];
        total += value * lengths[p] + (delivered[i] - value) * (1.0 - decay) / rate;
        delivered[i] = value + (delivered[i] - value) * decay;
      }
      out[i] = total / h;
    }
    if (r->torque_noise) out[i] += r->torque_noise[(size_t)k * N + i];
  }
}

/* ReversalSubsteps.count: the substeps of the period that starts at velocities V (the rotor's on a flexible
 * joint), the same operations in the same order (a ternary for numpy's minimum, which keeps a NaN) */
static int reversal_substeps(fdo_run *r, const double *V, int rows) {
  double largest = 0.0;
  for (int i = 0; i < N; ++i) {
    double u = rows == 2 && r->inverse_rotor[i] > 0.0 ? V[N + i] : V[i], ahead = 2.0 * u - r->reversal_previous[i];
    double slowest = u * ahead <= 0.0 ? 0.0 : (fabs(u) < fabs(ahead) ? fabs(u) : fabs(ahead));
    double ratio = slowest / r->smoothing, rate = r->reversal_viscous[i] + r->reversal_coulomb[i] / (1.0 + ratio * ratio);
    if (rate > largest) largest = rate;
    r->reversal_previous[i] = u;
  }
  largest = ceil(largest);
  return largest > r->substeps ? (int)largest : r->substeps;
}

static const double *external_at(const fdo_run *r, double t, int *cursor) {
  while (*cursor + 1 < r->edge_count && r->edge_times[*cursor + 1] <= t) ++*cursor;
  return r->edge_torques + (size_t)*cursor * N;
}

static int all_finite(const double *x, int count, int *bad) {
  for (int i = 0; i < count; ++i)
    if (!isfinite(x[i])) { *bad = i; return 0; }
  return 1;
}

/* Run samples run->next .. end-1; returns (and stores in run->fault) the reason it stopped early, 0 if none. */
int fdo_native_run(fdo_run *r, int end) {
  FDO_WORKSPACE work;
  plant_work pw;
  double qm[2 * N], tau[N], state_next[FDO_STATE_SIZE > 0 ? FDO_STATE_SIZE : 1];
  double diagnostics[FDO_DIAGNOSTICS_SIZE > 0 ? FDO_DIAGNOSTICS_SIZE : 1];
  double friction[N], q_start[N], v_start[N];
  configuration at_start = {{0}, {0}}, at_end = {{0}, {0}}; /* zeroed: gcc cannot see that have_start guards at_start */
  double start_acceleration[2 * N], nominal_acceleration[N], scratch[2 * N];
  double P[2 * N], V[2 * N], delivered[N], zero[N] = {0}, rotor_mass[N * N] = {0};
  double *vm = qm + N;
  int imex = r->scheme == 0 && r->has_friction;
  int rows = r->drive_on && r->flexible_on ? 2 : 1;
  int cursor = 0, have_start = 0;
  const friction_law link = {r->viscous, r->coulomb, r->smoothing};
  if (rows == 2)
    for (int i = 0; i < N; ++i) rotor_mass[i * N + i] = r->rotor_mass[i];
  r->fault = FDO_FAULT_NONE;
  if (end > r->steps) end = r->steps; /* the recorded arrays hold `steps` samples */
  for (int k = r->next; k < end; ++k) {
    double t = k * r->dt;
    if (!r->drive_on) {
      for (int i = 0; i < N; ++i) {
        qm[i] = r->q[i] + (r->noise ? r->noise[(size_t)k * 2 * N + i] : 0.0);
        vm[i] = r->v[i] + (r->noise ? r->noise[(size_t)k * 2 * N + N + i] : 0.0);
        if (r->quantum > 0) qm[i] = nearbyint(qm[i] / r->quantum) * r->quantum;
      }
    } else {
      for (int i = 0; i < N; ++i) { /* Drive.sensed, then the sensor noise */
        int on_rotor = rows == 2 && r->encoder_on_rotor && r->inverse_rotor[i] > 0.0;
        qm[i] = (on_rotor ? r->rotor[i] : r->q[i]) + (r->noise ? r->noise[(size_t)k * 2 * N + i] : 0.0);
        vm[i] = (on_rotor ? r->rotor[N + i] : r->v[i]) + (r->noise ? r->noise[(size_t)k * 2 * N + N + i] : 0.0);
      }
      drive_measure(r, k, qm, vm);
    }
    int bad = 0;
    if (!all_finite(qm, 2 * N, &bad)) {
      r->fault = FDO_FAULT_MEASUREMENT; r->fault_detail = bad % N; r->next = k;
      return r->fault;
    }
    const double *qr = r->q_ref + (size_t)k * N, *vr = r->v_ref + (size_t)k * N, *ar = r->a_ref + (size_t)k * N;
    int status = FDO_STEP(qm, vm, qr, vr, ar, r->state, r->params, tau, state_next, diagnostics, &work);
    if (status != 0) {
      r->fault = FDO_FAULT_STEP; r->fault_detail = status; r->next = k;
      return r->fault;
    }
    if (!all_finite(tau, N, &bad)) {
      r->fault = FDO_FAULT_TORQUE; r->fault_detail = bad; r->next = k;
      return r->fault;
    }
    memcpy(r->rec_q + (size_t)k * N, r->q, N * sizeof(double));
    memcpy(r->rec_v + (size_t)k * N, r->v, N * sizeof(double));
    memcpy(q_start, r->q, sizeof q_start);
    memcpy(v_start, r->v, sizeof v_start);
    memcpy(r->rec_tau + (size_t)k * N, tau, N * sizeof(double));
    if (FDO_DIAGNOSTICS_SIZE > 0)
      memcpy(r->rec_diagnostics + (size_t)k * FDO_DIAGNOSTICS_SIZE, diagnostics, FDO_DIAGNOSTICS_SIZE * sizeof(double));
    if (FDO_STATE_SIZE > 0) memcpy(r->state, state_next, FDO_STATE_SIZE * sizeof(double));
    if (r->drive_on) memcpy(r->commands + (size_t)(k % r->ring_size) * N, tau, N * sizeof(double));

    memcpy(P, r->q, N * sizeof(double));
    memcpy(V, r->v, N * sizeof(double));
    if (rows == 2) { memcpy(P + N, r->rotor, N * sizeof(double)); memcpy(V + N, r->rotor + N, N * sizeof(double)); }
    if (!imex) trigonometry(q_start, at_start.trig); /* for the nominal model below */
    else if (!have_start) configure(r, &pw, q_start, NULL, NULL, &at_start); /* else the previous period's last P3 */
    int substeps = imex && r->reversal_on ? reversal_substeps(r, V, rows) : r->substeps;
    double h = r->dt / substeps;
    for (int j = 0; j < substeps; ++j) {
      const double *d = external_at(r, t + j * h, &cursor), *torque = tau;
      if (r->drive_on) { drive_torque(r, k, j, h, zero, delivered); torque = delivered; }
      double *a_first = j == 0 ? start_acceleration : scratch;
      if (!imex) {
        rk4(r, &pw, P, V, rows, torque, d, h, a_first);
      } else if (imex_step(r, &pw, P, V, rows, rotor_mass, torque, d, h, j == 0 ? &at_start : &at_end, a_first,
                           &at_end, j == substeps - 1)) {
        r->fault = FDO_FAULT_FRICTION; r->next = k; return r->fault;
      }
    }
    memcpy(r->q, P, N * sizeof(double));
    memcpy(r->v, V, N * sizeof(double));
    if (rows == 2) { memcpy(r->rotor, P + N, N * sizeof(double)); memcpy(r->rotor + N, V + N, N * sizeof(double)); }
    if (imex) { /* true acceleration at t_k: the first stage lacks friction, qdd = a1 - M(q_k)^-1 D(v_k) */
      friction_torque(&link, v_start, friction);
      spd_solve(&pw, at_start.M, friction);
      for (int i = 0; i < N; ++i) start_acceleration[i] -= friction[i];
    }
    pw.arg[0] = q_start; pw.arg[1] = at_start.trig; pw.arg[2] = v_start; pw.arg[3] = tau;
    pw.res[0] = nominal_acceleration;
    FDO_PLANT_NOMINAL_DDQ(pw.arg, pw.res, pw.iw, pw.w, 0);
    for (int i = 0; i < N; ++i) r->rec_td[(size_t)k * N + i] = start_acceleration[i] - nominal_acceleration[i];
    if (imex) { at_start = at_end; have_start = 1; }
  }
  r->next = end;
  return FDO_FAULT_NONE;
}
