/* Driver of the compiled closed loop (dropfoot.sim.generated).
 *
 * Appended to the C that casadi generates for two functions of the shared equations,
 * dropfoot_law (one control sample of the controller law) and dropfoot_rk4_step (one RK4 step of
 * the plant with the ground contact), in the same translation unit so that the compiler can
 * inline them. It holds no equation: it only calls them in the order of the casadi graph
 * dropfoot.sim.generated.closed_loop_function (the fallback without a compiler), sample after
 * sample, the commands held over each sample's steps, steps with h = 0 skipped.
 *
 * Layout (column-major, as casadi): samples N_SAMPLE x n_samples, steps N_STEP x (m * n_samples),
 * x_out N_X x (m * n_samples) (the state after each step slot; a skipped slot repeats the state),
 * u_out N_U x n_samples. pid holds (integral, previous error, has previous) and is updated.
 */
#include <stdlib.h>

/* The sizes DROPFOOT_N_X, DROPFOOT_N_U, DROPFOOT_N_PID, DROPFOOT_N_SAMPLE, DROPFOOT_N_STEP and the
 * index DROPFOOT_ANKLE_THETA of the ankle angle in the state are #defined by the generator from
 * the Python tables (STATE_NAMES, SAMPLE_ROWS, ...), never written here. */

typedef struct {
  const casadi_real** arg;
  casadi_real** res;
  casadi_int* iw;
  casadi_real* w;
} dropfoot_work;

static int dropfoot_work_alloc(dropfoot_work* work, casadi_int n_arg, casadi_int n_res,
                               casadi_int n_iw, casadi_int n_w) {
  work->arg = (const casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(n_arg + 1));
  work->res = (casadi_real**)malloc(sizeof(casadi_real*) * (size_t)(n_res + 1));
  work->iw = (casadi_int*)malloc(sizeof(casadi_int) * (size_t)(n_iw + 1));
  work->w = (casadi_real*)malloc(sizeof(casadi_real) * (size_t)(n_w + 1));
  return work->arg && work->res && work->iw && work->w ? 0 : 1;
}

static void dropfoot_work_free(dropfoot_work* work) {
  free((void*)work->arg);
  free(work->res);
  free(work->iw);
  free(work->w);
}

CASADI_SYMBOL_EXPORT int dropfoot_loop_run(long n_samples, long m, double* x, double* pid,
                                           const double* samples, const double* steps,
                                           const double* p, const double* q, double* x_out,
                                           double* u_out) {
  casadi_int a, r, i, w;
  dropfoot_work law, step;
  double theta, pid_next[DROPFOOT_N_PID], x_next[DROPFOOT_N_X];
  long k, j, d;
  int failed = 0;
  dropfoot_law_work(&a, &r, &i, &w);
  if (dropfoot_work_alloc(&law, a, r, i, w)) return 2;
  dropfoot_rk4_step_work(&a, &r, &i, &w);
  if (dropfoot_work_alloc(&step, a, r, i, w)) {
    dropfoot_work_free(&law);
    return 2;
  }
  /* The arguments that stay put: bound once; the sample, its commands and the step per call. */
  law.arg[0] = &theta;
  law.arg[1] = pid;
  law.arg[3] = q;
  law.res[1] = pid_next;
  step.arg[0] = x;
  step.arg[3] = p;
  step.res[0] = x_next;
  for (k = 0; k < n_samples && !failed; ++k) {
    double* u = u_out + DROPFOOT_N_U * k;
    theta = x[DROPFOOT_ANKLE_THETA];
    law.arg[2] = samples + DROPFOOT_N_SAMPLE * k;
    law.res[0] = u;
    if (dropfoot_law(law.arg, law.res, law.iw, law.w, 0)) { failed = 1; break; }
    for (d = 0; d < DROPFOOT_N_PID; ++d) pid[d] = pid_next[d];
    step.arg[1] = u;
    for (j = 0; j < m; ++j) {
      const double* st = steps + DROPFOOT_N_STEP * (k * m + j);
      double* out = x_out + DROPFOOT_N_X * (k * m + j);
      if (st[0] > 0) {
        step.arg[2] = st;
        if (dropfoot_rk4_step(step.arg, step.res, step.iw, step.w, 0)) { failed = 1; break; }
        for (d = 0; d < DROPFOOT_N_X; ++d) x[d] = x_next[d];
      }
      for (d = 0; d < DROPFOOT_N_X; ++d) out[d] = x[d];
    }
  }
  dropfoot_work_free(&law);
  dropfoot_work_free(&step);
  return failed;
}
