// The gain schedule of controller/schedule.py (GainSchedule.update), natively: the same phases,
// thresholds and rate-limited scale, in the same floating-point order. Its state lives in the
// Python GainSchedule's own buffer (nine doubles, GainSchedule._STATE's order), so the Python
// object's phase, scale, force ... read what the native cycle wrote, and its reset, save_state and
// restore_state write what the native cycle reads (controller/native/glue.py). The parameters are
// copied in at attach (the glue makes them read-only on the Python object from then on).
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

struct Schedule {
  enum { F, F_SLOW, RATE, QUIET, CAP, CONTACT, PHASE, SCALE, TRANSIENTS, SIZE };
  enum { FREE = 0, TRANSIENT = 1, STEADY = 2 };

  // GainSchedule's parameters; NaN stands for None (force_change, oscillation_backoff).
  double free_scale = 1.0, transient_scale = 0.2, contact_scale = 1.0, contact_force = 2.0,
         release_ratio = 0.5, rate_threshold = 60.0, steady_rate = 20.0, steady_time = 0.3,
         force_change = 5.0, rise_time = 1.0, drop_rate = 0.0, filter_hz = 20.0, backoff = 0.5;
  double* s = nullptr;  // the state (SIZE doubles, owned by the Python object)

  void set(const std::vector<double>& p, double* state) {
    if (p.size() != 13) throw std::invalid_argument("impedance_native: 13 schedule parameters");
    free_scale = p[0];
    transient_scale = p[1];
    contact_scale = p[2];
    contact_force = p[3];
    release_ratio = p[4];
    rate_threshold = p[5];
    steady_rate = p[6];
    steady_time = p[7];
    force_change = p[8];
    rise_time = p[9];
    drop_rate = p[10];
    filter_hz = p[11];
    backoff = p[12];
    s = state;
  }

  double target() const {
    if (s[PHASE] == TRANSIENT) return transient_scale;
    if (s[PHASE] == STEADY) return std::min(contact_scale, s[CAP]);
    return free_scale;
  }

  void enter_transient() {
    if (s[PHASE] != TRANSIENT) s[TRANSIENTS] += 1.0;
    s[PHASE] = TRANSIENT;
    s[QUIET] = 0.0;
  }

  // GainSchedule.update(force, dt): the scale of this cycle.
  double update(double force, double dt) {
    if (!(dt > 0.0)) return s[SCALE];
    const double f = std::abs(force);
    const double alpha = 1.0 - std::exp(-2.0 * M_PI * filter_hz * dt);
    const double f_new = s[F] + alpha * (f - s[F]);
    const double rate = (f_new - s[F]) / dt;
    s[F] = f_new;
    s[RATE] = rate;
    if (s[CONTACT] != 0.0) {
      if (f_new < release_ratio * contact_force) s[CONTACT] = 0.0;
    } else if (f_new >= contact_force) {
      s[CONTACT] = 1.0;
      enter_transient();
    }
    const bool contact = s[CONTACT] != 0.0;
    const bool fast = std::abs(rate) > rate_threshold;
    const double phase = s[PHASE];
    if (phase == STEADY) {
      const double beta = 1.0 - std::exp(-dt / steady_time);
      s[F_SLOW] += beta * (f_new - s[F_SLOW]);
      const bool jump = !std::isnan(force_change) && std::abs(f_new - s[F_SLOW]) > force_change;
      if (fast || jump || !contact) {
        if ((fast || jump) && contact && !std::isnan(backoff) && s[SCALE] > transient_scale)
          s[CAP] = std::max(transient_scale, backoff * s[SCALE]);
        enter_transient();
      }
    } else if (phase == FREE) {
      if (fast) enter_transient();
    }
    if (s[PHASE] == TRANSIENT) {
      if (std::abs(rate) < steady_rate)
        s[QUIET] += dt;
      else
        s[QUIET] = 0.0;
      if (s[QUIET] >= steady_time) {
        if (contact) {
          s[PHASE] = STEADY;
          s[F_SLOW] = f_new;
        } else {
          s[PHASE] = FREE;
          s[CAP] = std::numeric_limits<double>::infinity();
        }
      }
    }
    // Rate-limited move towards the target (no step in the scale).
    const double tgt = target();
    double x = s[SCALE];
    if (tgt < x) {
      x = std::max(tgt, x - drop_rate * dt);
    } else if (tgt > x) {
      const double span = std::abs(tgt - transient_scale);
      const double up = span == 0.0 ? std::numeric_limits<double>::infinity() : span / rise_time;
      x = std::min(tgt, x + up * dt);
    }
    s[SCALE] = x;
    return x;
  }
};
