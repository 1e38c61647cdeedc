/* Part of the package written by sensorless_ctrl.deploy: replay a recorded run through ctrl_step.
 *
 *   ./replay [recording.bin [tol]]
 *
 * Prints one line: samples, the largest |tau_C - tau_sim| and |tau_sim| [N*m], the first sample
 * where the difference exceeds tol (relative to the largest torque; -1: none), and the samples
 * ctrl_step refused. Exits 0 when every sample was accepted; 2 when the recording is refused;
 * 3 when ctrl_init or ctrl_step refused a sample (its inputs are named on stderr).
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "controller.h"
#include "recording.h"

static void describe(char* out, size_t n, int status, int joint) {
  int bit, used = 0;
  out[0] = 0;
  for (bit = 1; bit <= CTRL_E_LAWS && used < (int)n; bit <<= 1)
    if (status & bit) used += snprintf(out + used, n - (size_t)used, "%s%s", used ? "; " : "", ctrl_fault_text(bit));
  if (joint >= 0 && used < (int)n) snprintf(out + used, n - (size_t)used, " (joint %d, %s)", joint + 1, ctrl_joint_name(joint));
}

int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : "recording.bin";
  double tol = argc > 2 ? atof(argv[2]) : 1e-12;
  char err[1024], why[512];
  rec_info info;
  long long k, first = -1, above = 0, refused = 0, first_refused = -1, bad_recorded = -1;
  double* rows = rec_load(path, &info, err, sizeof err);
  double* diff;
  double tau[CTRL_NV], max_abs = 0.0, max_tau = 0.0, t_refused = 0.0;
  int i, status, code = 0, joint = -1;
  ctrl_state s;
  if (!rows) {
    fprintf(stderr, "error: %s\n", err);
    return 2;
  }
  diff = (double*)malloc((size_t)info.samples * sizeof(double)); /* the harness's, not the controller's */
  if (!diff) {
    fprintf(stderr, "error: %s does not fit in memory\n", path);
    free(rows);
    return 2;
  }
  status = ctrl_init(&s, NULL, REC_Y(rows), REC_YV(rows));
  if (status != 0) {
    describe(why, sizeof why, status, ctrl_fault_joint(&s));
    fprintf(stderr, "error: ctrl_init refused the first sample of %s: %s\n", path, why);
    free(diff);
    free(rows);
    return 3;
  }
  for (k = 0; k < info.samples; ++k) {
    const double* r = rows + (size_t)k * REC_ROW;
    status = ctrl_step(&s, REC_T(r), REC_Y(r), REC_YV(r), REC_QR(r), REC_DQR(r), REC_DDQR(r), tau);
    if (status != 0) {
      if (first_refused < 0) {
        first_refused = k;
        code = status;
        joint = ctrl_fault_joint(&s);
        t_refused = REC_T(r);
      }
      ++refused;
    }
    diff[k] = 0.0;
    for (i = 0; i < CTRL_NV; ++i) {
      double d = fabs(tau[i] - REC_TAU(r)[i]);
      if (!isfinite(REC_TAU(r)[i]) && bad_recorded < 0) bad_recorded = k;
      if (!(d <= diff[k])) diff[k] = d; /* NaN propagates */
      if (fabs(REC_TAU(r)[i]) > max_tau) max_tau = fabs(REC_TAU(r)[i]);
    }
    if (!(diff[k] <= max_abs)) max_abs = diff[k];
  }
  for (k = 0; k < info.samples; ++k) /* relative to the run's largest torque */
    if (!(diff[k] <= tol * (max_tau > 0 ? max_tau : 1.0))) {
      if (first < 0) first = k;
      ++above;
    }
  printf("samples %lld max_abs_nm %.17g max_tau_nm %.17g relative %.17g first_above %lld above %lld refused %lld\n",
         info.samples, max_abs, max_tau, max_tau > 0 ? max_abs / max_tau : max_abs, first, above, refused);
  free(diff);
  free(rows);
  if (refused) {
    describe(why, sizeof why, code, joint);
    fprintf(stderr,
            "error: ctrl_step refused %lld of %lld samples of %s, the first at sample %lld (t = %.6g s): %s; it "
            "returned the safe torque there (%s)\n",
            refused, info.samples, path, first_refused, t_refused, why, ctrl_safe_torque_name(CTRL_SAFE_DEFAULT));
    return 3;
  }
  if (bad_recorded >= 0) {
    fprintf(stderr, "error: %s holds a torque that is not finite at sample %lld: the recorded run is not usable\n",
            path, bad_recorded);
    return 3;
  }
  return 0;
}
