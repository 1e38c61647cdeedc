/* Part of the package written by sensorless_ctrl.deploy: a libFuzzer target for ctrl_init and ctrl_step.
 *
 *   make fuzz-step && ./fuzz-step -runs=1000000 CORPUS_DIR     (reads recording.bin, or $SC_FUZZ_RECORDING)
 *
 * The fuzzer's bytes choose a configuration, then a sequence of calls on the recording's samples:
 * steps whose inputs have values replaced (NaN, infinities, huge, tiny or raw bit patterns, jumps,
 * NULL pointers), repeated or skipped samples, and new ctrl_init calls. Every call is checked:
 *   - the torque is finite, always;
 *   - an input that is not finite never passes: the step is refused;
 *   - a refused step leaves the observer's and the controller's states as they were, and its torque
 *     is the configured safe torque (zero; or the last accepted torque);
 *   - while no input has been changed since a ctrl_init at the first sample, the torques equal the
 *     recorded ones bit for bit (when the recording is the package's own, which replays exactly).
 * A failed check aborts, which the fuzzer reports as a crash with the input that caused it.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "controller.h"
#include "recording.h"

int LLVMFuzzerInitialize(int* argc, char*** argv);
int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

static double* rows;
static rec_info info;
static int exact; /* the recording replays bit for bit: the unchanged prefix is checked against it */

#define FIELDS 6 /* t, y, y_v, q_ref, dq_ref, ddq_ref */
static const int OFFSET[FIELDS] = {0, 1, 1 + CTRL_NQ, 1 + CTRL_NQ + CTRL_NV, 1 + 2 * CTRL_NQ + CTRL_NV,
                                   1 + 2 * CTRL_NQ + 2 * CTRL_NV};
static const int LENGTH[FIELDS] = {1, CTRL_NQ, CTRL_NV, CTRL_NQ, CTRL_NV, CTRL_NV};
static const int READ[FIELDS] = {1, 1, CTRL_READS_VELOCITY, 1, 1, 1}; /* fields ctrl_step reads */

static int replays_exactly(void) {
  ctrl_state s;
  double tau[CTRL_NV];
  long long k;
  if (ctrl_init(&s, NULL, REC_Y(rows), REC_YV(rows)) != 0) return 0;
  for (k = 0; k < info.samples && k < 200; ++k) {
    const double* r = rows + (size_t)k * REC_ROW;
    if (ctrl_step(&s, REC_T(r), REC_Y(r), REC_YV(r), REC_QR(r), REC_DQR(r), REC_DDQR(r), tau) != 0) return 0;
    if (memcmp(tau, REC_TAU(r), sizeof(tau)) != 0) return 0;
  }
  return 1;
}

int LLVMFuzzerInitialize(int* argc, char*** argv) {
  const char* path = getenv("SC_FUZZ_RECORDING");
  char err[1024];
  (void)argc;
  (void)argv;
  rows = rec_load(path ? path : "recording.bin", &info, err, sizeof err);
  if (!rows) {
    fprintf(stderr, "error: %s\n", err);
    exit(2);
  }
  exact = replays_exactly();
  return 0;
}

typedef struct {
  const uint8_t* p;
  size_t n;
} bytes;

static unsigned take(bytes* b) {
  unsigned v;
  if (b->n == 0) return 0;
  v = *b->p;
  ++b->p;
  --b->n;
  return v;
}

static double take_double(bytes* b) {
  unsigned char raw[8];
  double v;
  int i;
  for (i = 0; i < 8; ++i) raw[i] = (unsigned char)take(b);
  memcpy(&v, raw, sizeof v);
  return v;
}

/* The parts of the state a refused step must leave as they were. */
typedef struct {
  double obs[CTRL_OBS_LEN];
  double ctl[CTRL_CTL_LEN];
  double q_hat[CTRL_NQ], v_hat[CTRL_NV], q_last[CTRL_NQ], tau_last[CTRL_NV], t_last;
  int fresh;
} kept;

static void keep(const ctrl_state* s, kept* k) {
  memset(k, 0, sizeof(*k));
  memcpy(k->obs, s->obs, sizeof(k->obs));
  memcpy(k->ctl, s->ctl, sizeof(k->ctl));
  memcpy(k->q_hat, s->q_hat, sizeof(k->q_hat));
  memcpy(k->v_hat, s->v_hat, sizeof(k->v_hat));
  memcpy(k->q_last, s->q_last, sizeof(k->q_last));
  memcpy(k->tau_last, s->tau_last, sizeof(k->tau_last));
  k->t_last = s->t_last;
  k->fresh = s->fresh;
}

#define CHECK(cond)                                                          \
  do {                                                                       \
    if (!(cond)) {                                                           \
      fprintf(stderr, "fuzz_step: check failed at line %d: %s\n", __LINE__, #cond); \
      abort();                                                               \
    }                                                                        \
  } while (0)

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  bytes in;
  ctrl_config cfg;
  ctrl_state s;
  double row[REC_ROW], tau[CTRL_NV], zero[CTRL_NV];
  long long k = 0;
  int clean = 1, calls = 0, ready, i;
  in.p = data;
  in.n = size;
  memset(zero, 0, sizeof(zero));
  ctrl_default_config(&cfg);
  cfg.safe_torque = (int)(take(&in) % 3);
  cfg.max_missed = (int)(take(&in) % 12);
  ready = ctrl_init(&s, &cfg, REC_Y(rows), REC_YV(rows)) == 0;
  CHECK(ready); /* the recording's first sample is valid */
  while (in.n > 0 && calls < 256) {
    unsigned op = take(&in), changes = op >> 4;
    int j;
    const double* ptr[FIELDS];
    int nan_read = 0, status;
    kept before;
    ++calls;
    memcpy(row, rows + (size_t)k * REC_ROW, sizeof(row));
    if ((op & 15) == 0) { /* ctrl_init again, at this sample */
      status = ctrl_init(&s, &cfg, REC_Y(row), REC_YV(row));
      CHECK(status == 0);
      clean = k == 0;
      continue;
    }
    if ((op & 15) == 1) { /* lose some samples */
      k += 1 + take(&in) % 8;
      clean = 0;
      if (k >= info.samples) k = 0;
      continue;
    }
    for (j = 0; j < FIELDS; ++j) ptr[j] = row + OFFSET[j];
    for (j = 0; j < (int)changes; ++j) { /* replace some values */
      unsigned where = take(&in), kind = take(&in);
      int field = (int)(where % FIELDS), idx = (int)((where / FIELDS) % (unsigned)LENGTH[field]);
      double* x = row + OFFSET[field] + idx;
      switch (kind % 12) {
        case 0: *x = NAN; break;
        case 1: *x = INFINITY; break;
        case 2: *x = -INFINITY; break;
        case 3: *x = 1e300; break;
        case 4: *x = -1e300; break;
        case 5: *x = 1e-310; break;
        case 6: *x += 0.01 * (double)take(&in); break;
        case 7: *x = take_double(&in); break;
        case 8: *x = 0.0; break;
        case 9: *x = -*x; break;
        case 10: *x *= 1.0 + 1e-3 * (double)take(&in); break;
        default: ptr[field] = NULL; break;
      }
      clean = 0;
    }
    for (j = 0; j < FIELDS; ++j) /* what ctrl_step reads, after every change */
      if (READ[j] && ptr[j] != NULL)
        for (i = 0; i < LENGTH[j]; ++i) nan_read |= !isfinite(ptr[j][i]);
    if ((op & 15) == 2) clean = 0; /* the same sample again: its time does not advance */
    keep(&s, &before);
    status = ctrl_step(&s, ptr[0] ? ptr[0][0] : NAN, ptr[1], ptr[2], ptr[3], ptr[4], ptr[5], tau);
    for (i = 0; i < CTRL_NV; ++i) CHECK(isfinite(tau[i]));
    if (nan_read) CHECK(status != 0);
    if (status != 0) {
      kept after;
      keep(&s, &after);
      CHECK(memcmp(&before, &after, sizeof(kept)) == 0);
      if (cfg.safe_torque == CTRL_SAFE_ZERO) CHECK(memcmp(tau, zero, sizeof(tau)) == 0);
      if (cfg.safe_torque == CTRL_SAFE_HOLD) CHECK(memcmp(tau, before.tau_last, sizeof(tau)) == 0);
      clean = 0;
    } else if (clean && exact) {
      CHECK(memcmp(tau, REC_TAU(row), sizeof(tau)) == 0);
    }
    if ((op & 15) != 2 && ++k >= info.samples) { /* the recording again, from ctrl_init */
      k = 0;
      CHECK(ctrl_init(&s, &cfg, REC_Y(rows), REC_YV(rows)) == 0);
      clean = 1;
    }
  }
  return 0;
}
