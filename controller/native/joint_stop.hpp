// controller.stop.JointStop, natively (the maths in controller/stop.py's docstring, in its
// floating-point order): the controlled stop to rest from the state at the latch — every joint
// decelerating to rest at the same time T — then the hold of the stopped configuration, a
// joint-space PID about the reference with the model's gravity, its integral starting bumpless
// from the static load the actuators carried before the latch. The native loop's stop on an
// arm without brakes (controller/native/native_loop.hpp), as rt.watchdog.Watchdog's is.
#pragma once

#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/rnea.hpp>

#include <algorithm>
#include <cmath>
#include <vector>

struct JointStopN {
  // StopGains
  double frequency_hz = 5.0, damping_ratio = 1.5, integral_ratio = 0.15,
         integral_bound_fraction = 0.3, decel_torque_fraction = 0.5, max_stop_time_s = 0.5;
  const pinocchio::Model* model = nullptr;
  pinocchio::Data data;
  int nq = 0, nv = 0;
  bool euclidean = true, started = false;
  std::vector<double> lim, bound, kp, kd, ki, integral;
  Eigen::VectorXd q0, v0, q_ref, v_ref, e, step;
  double stop_time = 0.0, elapsed = 0.0;

  void configure(const pinocchio::Model& m, const std::vector<double>& gains,
                 const std::vector<double>& limit) {
    model = &m;
    data = pinocchio::Data(m);
    nq = m.nq;
    nv = m.nv;
    euclidean = nq == nv;
    frequency_hz = gains[0];
    damping_ratio = gains[1];
    integral_ratio = gains[2];
    integral_bound_fraction = gains[3];
    decel_torque_fraction = gains[4];
    max_stop_time_s = gains[5];
    lim = limit;
    bound.resize(nv);
    for (int j = 0; j < nv; ++j) bound[j] = integral_bound_fraction * lim[j];
    kp.assign(nv, 0.0);
    kd.assign(nv, 0.0);
    ki.assign(nv, 0.0);
    integral.assign(nv, 0.0);
    q0 = q_ref = Eigen::VectorXd::Zero(nq);
    v0 = v_ref = e = step = Eigen::VectorXd::Zero(nv);
  }

  // JointStop.start at the latch's (q, v); tau_static null: the integral starts at zero.
  void start(const double* q, const double* v, const double* tau_static) {
    for (int i = 0; i < nq; ++i) q0[i] = q[i];
    for (int j = 0; j < nv; ++j) v0[j] = v[j];
    pinocchio::crba(*model, data, q0);
    const double w = 2.0 * M_PI * frequency_hz;
    double T = 0.0;
    for (int j = 0; j < nv; ++j) {
      const double m = std::max(data.M(j, j), 1e-6);  // crba: the armature included
      kp[j] = m * w * w;
      kd[j] = 2.0 * damping_ratio * w * m;
      ki[j] = kp[j] * (integral_ratio * w);
      const double a_max = decel_torque_fraction * lim[j] / m;  // [rad/s²]
      T = std::max(T, std::abs(v0[j]) / a_max);
    }
    stop_time = std::min(T, max_stop_time_s);
    std::fill(integral.begin(), integral.end(), 0.0);
    if (tau_static != nullptr) {
      bool finite = true;
      for (int j = 0; j < nv; ++j) finite &= std::isfinite(tau_static[j]);
      if (finite) {
        const Eigen::VectorXd& g = pinocchio::computeGeneralizedGravity(*model, data, q0);
        for (int j = 0; j < nv; ++j)
          integral[j] = std::min(std::max(tau_static[j] - g[j], -bound[j]), bound[j]);
      }
    }
    elapsed = 0.0;
    reference();
    started = true;
  }

  bool stopped() const { return started && elapsed >= stop_time; }

  // q_ref, v_ref at `elapsed` (the deceleration profile).
  void reference() {
    const double t = elapsed, T = stop_time;
    double s = 0.0, rate = 0.0;
    if (T <= 0.0) {
      s = 0.0, rate = 0.0;
    } else if (t < T) {
      s = t - t * t / (2.0 * T), rate = 1.0 - t / T;
    } else {
      s = 0.5 * T, rate = 0.0;
    }
    for (int j = 0; j < nv; ++j) v_ref[j] = v0[j] * rate;
    if (euclidean) {
      for (int j = 0; j < nv; ++j) q_ref[j] = q0[j] + v0[j] * s;
    } else {
      for (int j = 0; j < nv; ++j) step[j] = v0[j] * s;
      pinocchio::integrate(*model, q0, step, q_ref);
    }
  }

  void advance(double dt) {
    if (dt > 0.0) {
      elapsed += dt;
      reference();
    }
  }

  // JointStop.torque at a trusted sample (q, v), the stop advanced by dt [s].
  void torque(const double* q, const double* v, double dt, double* out) {
    advance(dt);
    Eigen::Map<const Eigen::VectorXd> qm(q, nq);
    if (euclidean)
      for (int j = 0; j < nv; ++j) e[j] = q_ref[j] - q[j];
    else
      pinocchio::difference(*model, qm, q_ref, e);
    if (dt > 0.0)
      for (int j = 0; j < nv; ++j)
        integral[j] = std::min(std::max(integral[j] + ki[j] * e[j] * dt, -bound[j]), bound[j]);
    const Eigen::VectorXd& g = pinocchio::computeGeneralizedGravity(*model, data, qm);
    for (int j = 0; j < nv; ++j)
      out[j] = ((g[j] + kp[j] * e[j]) + (v_ref[j] - v[j]) * kd[j]) + integral[j];
    finish(out);
  }

  // JointStop.hold_torque: the sample cannot be trusted: ĝ(q_ref) + τ_i, the integral frozen.
  void hold_torque(double dt, double* out) {
    advance(dt);
    const Eigen::VectorXd& g = pinocchio::computeGeneralizedGravity(*model, data, q_ref);
    for (int j = 0; j < nv; ++j) out[j] = g[j] + integral[j];
    finish(out);
  }

  void finish(double* out) const {
    bool finite = true;
    for (int j = 0; j < nv; ++j) {
      out[j] = std::min(std::max(out[j], -lim[j]), lim[j]);
      finite &= std::isfinite(out[j]);
    }
    if (!finite) std::fill(out, out + nv, 0.0);
  }
};
