/* Part of the package written by sensorless_ctrl.deploy: a libFuzzer target for the recording reader.
 *
 *   make fuzz-recording && ./fuzz-recording -runs=1000000 CORPUS_DIR
 *
 * Any bytes go to rec_parse; what it accepts is read back sample by sample (rec_row) and replayed
 * through ctrl_init and ctrl_step. Aborts (a crash the fuzzer reports) when a refusal gives no
 * reason, when an accepted file announces more samples than it holds, or when a torque is not finite.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

#include "controller.h"
#include "recording.h"

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  rec_info info;
  char err[512];
  double row[REC_ROW], tau[CTRL_NV];
  ctrl_state s;
  long long k;
  int i;
  err[0] = 0;
  if (rec_parse(data, size, &info, err, sizeof err) != 0) {
    if (err[0] == 0) abort(); /* every refusal says why */
    return 0;
  }
  if (info.samples < 1 || (size_t)info.samples > (size - REC_HEADER_BYTES) / (REC_ROW * sizeof(double))) abort();
  for (k = 0; k < info.samples && k < 64; ++k) {
    rec_row(data, k, row);
    if (k == 0) (void)ctrl_init(&s, NULL, REC_Y(row), REC_YV(row)); /* refused: the steps say not ready */
    (void)ctrl_step(&s, REC_T(row), REC_Y(row), REC_YV(row), REC_QR(row), REC_DQR(row), REC_DDQR(row), tau);
    for (i = 0; i < CTRL_NV; ++i)
      if (!isfinite(tau[i])) abort();
  }
  return 0;
}
