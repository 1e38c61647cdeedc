/* Part of the package written by sensorless_ctrl.deploy: ctrl_step's execution time on recorded inputs.
 *
 *   ./timing [recording.bin [steps]]
 *
 * Prints one line: steps, min / median / 99.9 % / max microseconds per step, the sample time, the
 * steps ctrl_step refused and the bytes of ctrl_state. Each pass over the recording starts with ctrl_init.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "controller.h"
#include "recording.h"

#define BIN_NS 10
#define BINS 100000 /* up to 1 ms in 10 ns bins; slower steps are counted in the last */
static long long hist[BINS];

static double now_ns(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e9 * (double)ts.tv_sec + (double)ts.tv_nsec;
}

static double quantile(long long steps, double q) {
  long long want = (long long)(q * (double)(steps - 1)), seen = 0;
  int b;
  for (b = 0; b < BINS; ++b) {
    seen += hist[b];
    if (seen > want) return (b + 0.5) * BIN_NS * 1e-3;
  }
  return BINS * BIN_NS * 1e-3;
}

int main(int argc, char** argv) {
  const char* path = argc > 1 ? argv[1] : "recording.bin";
  long long steps = argc > 2 ? atoll(argv[2]) : 1000000, k, done = 0, refused = 0;
  char err[1024];
  rec_info info;
  double* rows = rec_load(path, &info, err, sizeof err);
  double tau[CTRL_NV], lo = 1e300, hi = 0.0, sink = 0.0;
  ctrl_state s;
  if (!rows) {
    fprintf(stderr, "error: %s\n", err);
    return 2;
  }
  if (steps < 1) steps = 1;
  while (done < steps) { /* the recording over and over, each pass from ctrl_init */
    if (ctrl_init(&s, NULL, REC_Y(rows), REC_YV(rows)) != 0) {
      fprintf(stderr, "error: ctrl_init refused the first sample of %s (see ./replay)\n", path);
      free(rows);
      return 3;
    }
    for (k = 0; k < info.samples && done < steps; ++k, ++done) {
      const double* r = rows + (size_t)k * REC_ROW;
      double t0 = now_ns(), dt;
      long long b;
      if (ctrl_step(&s, REC_T(r), REC_Y(r), REC_YV(r), REC_QR(r), REC_DQR(r), REC_DDQR(r), tau) != 0) ++refused;
      dt = now_ns() - t0;
      sink += tau[0];
      b = (long long)(dt / BIN_NS);
      hist[b < BINS ? b : BINS - 1] += 1;
      if (dt < lo) lo = dt;
      if (dt > hi) hi = dt;
    }
  }
  printf("steps %lld min_us %.3f median_us %.3f p999_us %.3f max_us %.3f Ts_us %.3f refused %lld state_bytes %zu\n",
         steps, lo * 1e-3, quantile(steps, 0.5), quantile(steps, 0.999), hi * 1e-3, CTRL_TS_S * 1e6, refused,
         sizeof(ctrl_state));
  free(rows);
  return sink == 12345.678 ? 4 : 0; /* keeps the torques live */
}
