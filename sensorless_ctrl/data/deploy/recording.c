/* Part of the package written by sensorless_ctrl.deploy: the reader of recording.bin (see recording.h). */
#include "recording.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static long long read_i64(const unsigned char* p) {
  long long v;
  memcpy(&v, p, sizeof v);
  return v;
}

static double read_f64(const unsigned char* p) {
  double v;
  memcpy(&v, p, sizeof v);
  return v;
}

int rec_parse(const unsigned char* buf, size_t len, rec_info* info, char* err, size_t n_err) {
  char name[33];
  long long id, nq, nv, n, has_v;
  double ts;
  size_t i, row_bytes = (size_t)REC_ROW * sizeof(double), room;
  if (len < REC_HEADER_BYTES || memcmp(buf, "SCREC001", 8) != 0) {
    snprintf(err, n_err, "is not a recording of sensorless_ctrl (bad header)");
    return -1;
  }
  id = read_i64(buf + 8);
  for (i = 0; i < 32; ++i) { /* printable, for the messages */
    unsigned char c = buf[16 + i];
    name[i] = (char)(c == 0 ? 0 : (c < 32 || c > 126) ? '?' : c);
  }
  name[32] = 0;
  nq = read_i64(buf + 48);
  nv = read_i64(buf + 56);
  n = read_i64(buf + 64);
  has_v = read_i64(buf + 72);
  ts = read_f64(buf + 80);
  if (id != CTRL_ROBOT_ID || nq != CTRL_NQ || nv != CTRL_NV) {
    snprintf(err, n_err,
             "is a recording of robot '%s' (id %lld, nq = %lld, nv = %lld); this controller is built for '%s' "
             "(id %lld, nq = %d, nv = %d)",
             name, id, nq, nv, CTRL_ROBOT_NAME, (long long)CTRL_ROBOT_ID, CTRL_NQ, CTRL_NV);
    return -1;
  }
  if (!(ts == CTRL_TS_S)) {
    snprintf(err, n_err, "was sampled every %g s; this controller runs every %g s", ts, CTRL_TS_S);
    return -1;
  }
  if (has_v != 0 && has_v != 1) {
    snprintf(err, n_err, "is not a recording of sensorless_ctrl (its velocity flag is %lld, not 0 or 1)", has_v);
    return -1;
  }
  if (CTRL_READS_VELOCITY && !has_v) {
    snprintf(err, n_err, "holds no velocity measurement, which this controller's observer reads");
    return -1;
  }
  room = (len - REC_HEADER_BYTES) / row_bytes;
  if (n < 1) {
    snprintf(err, n_err, "holds no sample (%lld announced)", n);
    return -1;
  }
  if ((unsigned long long)n > (unsigned long long)room) {
    snprintf(err, n_err, "is cut short (%lld samples announced, %zu complete)", n, room);
    return -1;
  }
  if (len != REC_HEADER_BYTES + (size_t)n * row_bytes) {
    snprintf(err, n_err, "has %zu bytes after its %lld samples", len - REC_HEADER_BYTES - (size_t)n * row_bytes, n);
    return -1;
  }
  info->samples = n;
  info->has_velocity = (int)has_v;
  info->ts = ts;
  return 0;
}

void rec_row(const unsigned char* buf, long long k, double* row) {
  memcpy(row, buf + REC_HEADER_BYTES + (size_t)k * REC_ROW * sizeof(double), REC_ROW * sizeof(double));
}

double* rec_load(const char* path, rec_info* info, char* err, size_t n_err) {
  FILE* f = fopen(path, "rb");
  unsigned char* buf = NULL;
  double* rows = NULL;
  size_t len = 0, cap = 0;
  if (!f) {
    snprintf(err, n_err, "cannot open %s", path);
    return NULL;
  }
  for (;;) { /* the whole file, whatever its length */
    size_t got;
    if (len == cap) {
      unsigned char* more;
      cap = cap ? 2 * cap : 65536;
      more = (unsigned char*)realloc(buf, cap);
      if (!more) {
        snprintf(err, n_err, "%s does not fit in memory", path);
        free(buf);
        fclose(f);
        return NULL;
      }
      buf = more;
    }
    got = fread(buf + len, 1, cap - len, f);
    len += got;
    if (got == 0) break;
  }
  fclose(f);
  if (rec_parse(buf, len, info, err, n_err) == 0) {
    rows = (double*)malloc((size_t)info->samples * REC_ROW * sizeof(double));
    if (!rows) {
      snprintf(err, n_err, "%s does not fit in memory", path);
    } else {
      long long k;
      for (k = 0; k < info->samples; ++k) rec_row(buf, k, rows + (size_t)k * REC_ROW);
    }
  } else {
    char reason[512];
    snprintf(reason, sizeof reason, "%s", err);
    snprintf(err, n_err, "%s %s", path, reason);
  }
  free(buf);
  return rows;
}
