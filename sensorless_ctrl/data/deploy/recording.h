/* Part of the package written by sensorless_ctrl.deploy: the reader of recording.bin.
 *
 * recording.bin: "SCREC001", int64 robot id, 32-byte robot name, int64 nq, nv, samples,
 * has_velocity (0 or 1), double Ts; then per sample t, y[nq], y_v[nv], q_ref[nq], dq_ref[nv],
 * ddq_ref[nv], tau_sim[nv] (doubles, this machine's byte order). The reader checks every field
 * against the controller it is built with and the file's length against the samples announced.
 */
#ifndef SENSORLESS_CTRL_RECORDING_H
#define SENSORLESS_CTRL_RECORDING_H

#include <stddef.h>

#include "controller.h"

#define REC_HEADER_BYTES 88
#define REC_ROW (1 + 2 * CTRL_NQ + 4 * CTRL_NV) /* doubles per sample */

typedef struct {
  long long samples;
  int has_velocity;
  double ts;
} rec_info;

/* Check the bytes of a recording for this controller. Returns 0 and fills info, or -1 and a
 * one-line reason in err that follows the file's name ("is cut short ..."), never empty. Reads nothing beyond buf[len - 1]. */
int rec_parse(const unsigned char* buf, size_t len, rec_info* info, char* err, size_t n_err);

/* Copy sample k of a parsed recording into row[REC_ROW]. */
void rec_row(const unsigned char* buf, long long k, double* row);

/* Read and check a recording file: its samples as one array of samples * REC_ROW doubles (malloc'd,
 * the harness's memory, not the controller's), or NULL and a reason in err. */
double* rec_load(const char* path, rec_info* info, char* err, size_t n_err);

#define REC_T(r) ((r)[0])
#define REC_Y(r) ((r) + 1)
#define REC_YV(r) ((r) + 1 + CTRL_NQ)
#define REC_QR(r) ((r) + 1 + CTRL_NQ + CTRL_NV)
#define REC_DQR(r) ((r) + 1 + 2 * CTRL_NQ + CTRL_NV)
#define REC_DDQR(r) ((r) + 1 + 2 * CTRL_NQ + 2 * CTRL_NV)
#define REC_TAU(r) ((r) + 1 + 2 * CTRL_NQ + 3 * CTRL_NV)

#endif
