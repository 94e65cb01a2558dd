/* C timing harness for fdo-pin's generated code, built by benchmarks/codegen.py.
 *
 * Usage: harness INPUTS.bin N_SETS TARGET_SECONDS REPEATS
 *
 * harness_config.h (written by codegen.py next to the generated sources) includes
 * <robot>_dynamics.h and <prefix>_step.h and defines DYN(name) -> <robot>_<name>,
 * CTRL(name) -> <prefix>_<name>, and N, STATE_SIZE, DIAG_SIZE, PARAMS (the generated
 * <PREFIX>_DEFAULT_PARAMS initializer).
 *
 * INPUTS.bin holds N_SETS input sets of 6 N doubles each: q, v, tau, q_ref, v_ref, a_ref.
 * Every kernel cycles through the sets; the FDO-NTSMC step gets the state
 * <prefix>_initial_state_from(v) of its set. Per kernel the harness picks the number of calls
 * per repeat so that one repeat takes about TARGET_SECONDS, runs one untimed warm-up repeat and
 * REPEATS timed ones (kernels take turns within a repeat, like pinocchio_cpp/harness.cpp), and
 * prints the median ns per call:
 *
 *   M <ns>  C <ns>  g <ns>  nle <ns>  ddq <ns>  step <ns>     (one per line)
 *   # nonfinite_step <count of sets whose tau is not finite>
 *   # checksum <value>
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "harness_config.h"

typedef int (*casadi_work)(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w);

#define N_KERNELS 6
static const char* kernel_names[N_KERNELS] = {"M", "C", "g", "nle", "ddq", "step"};

static int n_sets;
static double *q_in, *v_in, *tau_in, *qr_in, *vr_in, *ar_in, *states;
static const double params[] = PARAMS;
static double out[N * N], state_next[STATE_SIZE + 1], diagnostics[DIAG_SIZE + 1];
static const casadi_real* dyn_arg[8];
static casadi_real* dyn_res[4];
static casadi_int* dyn_iw;
static casadi_real* dyn_w;
static CTRL(workspace) work;
static volatile double checksum;

static double now_seconds(void) {
  struct timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* n calls of one kernel cycling through the sets; returns the elapsed wall time (s). */
static double run_kernel(int kernel, long n) {
  double sum = 0.0, t0 = now_seconds();
  long i;
  int k = 0;
  for (i = 0; i < n; ++i) {
    const double *q = q_in + (long)k * N, *v = v_in + (long)k * N;
    switch (kernel) {
      case 0: dyn_arg[0] = q; dyn_res[0] = out; DYN(M)(dyn_arg, dyn_res, dyn_iw, dyn_w, 0); break;
      case 1: dyn_arg[0] = q; dyn_arg[1] = v; dyn_res[0] = out; DYN(C)(dyn_arg, dyn_res, dyn_iw, dyn_w, 0); break;
      case 2: dyn_arg[0] = q; dyn_res[0] = out; DYN(g)(dyn_arg, dyn_res, dyn_iw, dyn_w, 0); break;
      case 3: dyn_arg[0] = q; dyn_arg[1] = v; dyn_res[0] = out; DYN(nle)(dyn_arg, dyn_res, dyn_iw, dyn_w, 0); break;
      case 4:
        dyn_arg[0] = q; dyn_arg[1] = v; dyn_arg[2] = tau_in + (long)k * N; dyn_res[0] = out;
        DYN(ddq)(dyn_arg, dyn_res, dyn_iw, dyn_w, 0);
        break;
      default:
        CTRL(step)(q, v, qr_in + (long)k * N, vr_in + (long)k * N, ar_in + (long)k * N,
                   states + (long)k * STATE_SIZE, params, out, state_next, diagnostics, &work);
        break;
    }
    sum += out[0];
    if (++k == n_sets) k = 0;
  }
  checksum += sum;
  return now_seconds() - t0;
}

static int compare(const void* a, const void* b) {
  double x = *(const double*)a, y = *(const double*)b;
  return (x > y) - (x < y);
}

int main(int argc, char** argv) {
  casadi_work works[5] = {DYN(M_work), DYN(C_work), DYN(g_work), DYN(nle_work), DYN(ddq_work)};
  casadi_int max_iw = 1, max_w = 1;
  long calls[N_KERNELS];
  double target, *samples;
  int repeats, kernel, r, k, nonfinite = 0;
  FILE* file;
  double* buffer;
  if (argc != 5) {
    fprintf(stderr, "usage: %s INPUTS.bin N_SETS TARGET_SECONDS REPEATS\n", argv[0]);
    return 2;
  }
  n_sets = atoi(argv[2]);
  target = atof(argv[3]);
  repeats = atoi(argv[4]);
  if (n_sets <= 0 || target <= 0 || repeats <= 0) return 2;

  buffer = malloc(sizeof(double) * 6 * N * (size_t)n_sets);
  states = malloc(sizeof(double) * (STATE_SIZE + 1) * (size_t)n_sets);
  samples = malloc(sizeof(double) * (size_t)repeats * N_KERNELS);
  file = fopen(argv[1], "rb");
  if (!buffer || !states || !samples || !file) return 1;
  if (fread(buffer, sizeof(double), 6 * N * (size_t)n_sets, file) != 6 * N * (size_t)n_sets) return 1;
  fclose(file);
  q_in = buffer; v_in = q_in + N * n_sets; tau_in = v_in + N * n_sets;
  qr_in = tau_in + N * n_sets; vr_in = qr_in + N * n_sets; ar_in = vr_in + N * n_sets;

  for (kernel = 0; kernel < 5; ++kernel) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    works[kernel](&sz_arg, &sz_res, &sz_iw, &sz_w);
    if (sz_arg > 8 || sz_res > 4) return 1;
    if (sz_iw > max_iw) max_iw = sz_iw;
    if (sz_w > max_w) max_w = sz_w;
  }
  dyn_iw = malloc(sizeof(casadi_int) * (size_t)max_iw);
  dyn_w = malloc(sizeof(casadi_real) * (size_t)max_w);
  if (!dyn_iw || !dyn_w) return 1;

  for (k = 0; k < n_sets; ++k) {
    int i;
    if (CTRL(initial_state_from)(v_in + (long)k * N, params, states + (long)k * STATE_SIZE, &work)) return 1;
    CTRL(step)(q_in + (long)k * N, v_in + (long)k * N, qr_in + (long)k * N, vr_in + (long)k * N,
               ar_in + (long)k * N, states + (long)k * STATE_SIZE, params, out, state_next, diagnostics, &work);
    for (i = 0; i < N; ++i) {
      if (!isfinite(out[i])) { ++nonfinite; break; }
    }
  }

  /* Calibrate: calls per repeat so that one repeat of a kernel takes about `target` seconds. */
  for (kernel = 0; kernel < N_KERNELS; ++kernel) {
    long n = 16;
    double t = run_kernel(kernel, n);
    while (t < 0.02) {
      n *= 4;
      t = run_kernel(kernel, n);
    }
    calls[kernel] = (long)(target * (double)n / t) + 1;
  }
  for (r = -1; r < repeats; ++r) {
    for (kernel = 0; kernel < N_KERNELS; ++kernel) {
      double t = run_kernel(kernel, calls[kernel]);
      if (r >= 0) samples[kernel * repeats + r] = 1e9 * t / (double)calls[kernel];
    }
  }
  for (kernel = 0; kernel < N_KERNELS; ++kernel) {
    double* x = samples + kernel * repeats;
    qsort(x, (size_t)repeats, sizeof(double), compare);
    printf("%s %.2f\n", kernel_names[kernel], repeats % 2 ? x[repeats / 2] : 0.5 * (x[repeats / 2 - 1] + x[repeats / 2]));
  }
  printf("# nonfinite_step %d\n", nonfinite);
  printf("# checksum %.17g\n", checksum);
  return 0;
}
