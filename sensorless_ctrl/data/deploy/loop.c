/* Part of the package written by sensorless_ctrl.deploy: a fixed-rate control loop to start from.
 *
 *   make loop && ./loop [seconds [recording.bin]]
 *
 * The loop a real controller runs: wake at absolute times k * CTRL_TS_S (POSIX clock_nanosleep on
 * CLOCK_MONOTONIC with TIMER_ABSTIME, so that the period does not drift), read the sensors, call
 * ctrl_step with the sample's time, write the torques, count overruns. Here the sensors and the
 * reference are the recording (over and over, each pass from ctrl_init) and the torques go
 * nowhere: replace read_sample() and write_torques() with the robot's I/O.
 *
 * Missed deadlines: ctrl_step assumes its samples are CTRL_TS_S apart. When a step ends after the
 * next wake-up time, the loop counts an overrun and runs the next sample at once (it catches up
 * without skipping a sample, so the controller's time stays the robot's); if it falls a whole
 * period behind it says so on stderr. Run it with real-time priority (SCHED_FIFO) on an isolated
 * core for a real arm; this example only shows the structure and measures the jitter.
 */
#define _POSIX_C_SOURCE 200112L
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "controller.h"
#include "recording.h"

static double* rows;
static rec_info info;

/* The robot's sensors and reference at sample k: here, a row of the recording (t, y, y_v, q_ref, ...). */
static const double* read_sample(long long k) { return rows + (size_t)(k % info.samples) * REC_ROW; }

/* The robot's actuators; here, nowhere. */
static void write_torques(const double* tau) { (void)tau; }

static void add_ns(struct timespec* t, long long ns) {
  t->tv_nsec += ns;
  while (t->tv_nsec >= 1000000000L) {
    t->tv_nsec -= 1000000000L;
    t->tv_sec += 1;
  }
}

static long long diff_ns(const struct timespec* a, const struct timespec* b) { /* a - b */
  return (long long)(a->tv_sec - b->tv_sec) * 1000000000LL + (long long)(a->tv_nsec - b->tv_nsec);
}

int main(int argc, char** argv) {
  double seconds = argc > 1 ? atof(argv[1]) : 2.0;
  const char* path = argc > 2 ? argv[2] : "recording.bin";
  const long long period_ns = (long long)(CTRL_TS_S * 1e9 + 0.5);
  long long k, samples, overruns = 0, behind = 0, refused = 0, worst_late_ns = 0;
  char err[1024];
  double tau[CTRL_NV];
  ctrl_state s;
  struct timespec next, now;
  rows = rec_load(path, &info, err, sizeof err);
  if (!rows) {
    fprintf(stderr, "error: %s\n", err);
    return 2;
  }
  if (!(seconds > 0)) seconds = 2.0;
  samples = (long long)(seconds / CTRL_TS_S);
  clock_gettime(CLOCK_MONOTONIC, &next);
  for (k = 0; k < samples; ++k) {
    const double* r = read_sample(k);
    long long late;
    if (k % info.samples == 0 && ctrl_init(&s, NULL, REC_Y(r), REC_YV(r)) != 0) { /* a pass's first sample */
      fprintf(stderr, "error: ctrl_init refused the first sample\n");
      free(rows);
      return 3;
    }
    if (ctrl_step(&s, REC_T(r), REC_Y(r), REC_YV(r), REC_QR(r), REC_DQR(r), REC_DDQR(r), tau) != 0) ++refused;
    write_torques(tau);
    add_ns(&next, period_ns);
    clock_gettime(CLOCK_MONOTONIC, &now);
    late = diff_ns(&now, &next);
    if (late > 0) { /* the step ended after the next wake-up: run the next sample at once */
      ++overruns;
      if (late > worst_late_ns) worst_late_ns = late;
      if (late >= period_ns) ++behind;
      continue;
    }
    for (;;) { /* a signal may wake it early (EINTR): sleep again to the same absolute time */
      int rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &next, NULL);
      if (rc == 0) break;
      if (rc != EINTR) {
        fprintf(stderr, "error: clock_nanosleep failed (%d)\n", rc);
        free(rows);
        return 1;
      }
    }
  }
  printf("samples %lld period_us %.3f overruns %lld behind %lld worst_late_us %.3f refused %lld\n", samples,
         period_ns * 1e-3, overruns, behind, worst_late_ns * 1e-3, refused);
  if (behind) fprintf(stderr, "note: the loop fell a whole period behind %lld times\n", behind);
  free(rows);
  return 0;
}
