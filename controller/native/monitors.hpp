// The latching sensor monitors of rt.monitors.MonitoredWatchdog, natively (the same thresholds,
// order and faults): an encoder glitch (|Δq − vΔt| beyond encoder_jump_rad · k², k the gap in
// periods; the glitched q is not remembered, so it never becomes the stop's), a stuck force
// sensor (the wrench bit-identical over stuck_cycles new samples), a force beyond the sensor's
// range. A threshold <= 0 turns its check off. Used by the native loop (native_loop.hpp).
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <vector>

// Fault codes, as the native loop's (rt/native_loop.py FAULTS).
enum MonitorFault { M_ENCODER = 10, M_FORCE_RANGE = 11, M_FORCE_STUCK = 12 };

struct Monitored {
  int code = 0;
  double a = 0.0, b = 0.0;
};

struct SensorMonitors {
  double range = -1.0, jump = -1.0, period = 1e-3;  // MonitorConfig [N], [rad], [s]
  int64_t stuck = 0;                                // [samples]
  std::vector<double> prev_q;
  double prev_t = 0.0, last_raw[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  bool have_prev = false;
  int64_t same = 0, stuck_seq = -1;

  void reset() {
    have_prev = false;
    same = 0;
    stuck_seq = -1;
  }

  // The checks on a finite sample (q, v, wrench contiguous in qvw, its time t and sequence
  // number); the faults found go to out (at most 3), their number is returned. *suspect: q
  // glitched.
  int check(const double* qvw, int nq, int nv, double t, int64_t seq, Monitored* out,
            bool* suspect) {
    const double *q = qvw, *v = q + nq, *w = v + nv;
    int n = 0;
    *suspect = false;
    if (jump > 0.0 && have_prev && nq == nv) {
      const double dt = t - prev_t;
      if (std::isfinite(dt) && dt >= 0.0) {
        int jmax = 0;
        double dmax = -1.0;
        for (int j = 0; j < nq; ++j) {
          const double d = std::abs((q[j] - prev_q[j]) - v[j] * dt);
          if (d > dmax) {
            dmax = d;
            jmax = j;
          }
        }
        const double gaps = std::max(1.0, dt / period);  // a stall's gap allows more
        if (dmax > jump * gaps * gaps) {
          *suspect = true;
          out[n++] = {M_ENCODER, double(jmax), q[jmax] - prev_q[jmax]};
        }
      }
    }
    if (!*suspect) {
      for (int j = 0; j < nq; ++j) prev_q[j] = q[j];
      prev_t = t;
      have_prev = true;
    }
    if (stuck > 0 && seq != stuck_seq) {  // new samples only (a repeat is staleness)
      stuck_seq = seq;
      bool equal = true;
      for (int i = 0; i < 6; ++i) equal &= w[i] == last_raw[i];
      if (equal) {
        if (++same >= stuck) out[n++] = {M_FORCE_STUCK, double(same), double(stuck)};
      } else {
        same = 0;
        for (int i = 0; i < 6; ++i) last_raw[i] = w[i];
      }
    }
    if (range > 0.0) {
      const double f = std::hypot(w[0], w[1], w[2]);
      if (f > range) out[n++] = {M_FORCE_RANGE, f, range};
    }
    return n;
  }
};
