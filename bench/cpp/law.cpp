// C++ floor for `impedance bench latency`: the same per-cycle law as controller.ImpedanceController
// and the Python baselines in bench/baselines.py, written directly against Pinocchio's C++ API.
//
// Per cycle (SPEC §2, eqs. 2-6), for a sample (q, v, wrench, dt):
//   a_hat += alpha ((v - v_prev)/dt - a_hat), alpha = 1 - exp(-2 pi f_c dt)   (low-pass diff.)
//   forwardKinematics(q, v, a_hat); computeJointJacobians; updateFramePlacement(frame [, sensor])
//   J = getFrameJacobian(frame, LOCAL_WORLD_ALIGNED) (task rows); Xdot = J v;
//   Xddot = classical frame acceleration (LOCAL_WORLD_ALIGNED)
//   F_e = rows of (R_s f, R_s m [+ (p_s - p_e) x R_s f for a pose task])  (sensor -> world axes)
//   delta = X_m - X_d: semi-implicit Euler of M_o dd + B_o d' + K_o d = F_e   (eq. 6), h = min(dt, max_dt)
//   e_d = X_d - X, e = X_m - X (orientation: log3(R_d R^T), log3(exp3(delta) R_d R^T))
//   e' = Xdot_d + delta' - Xdot
//   integral += h e unless the previous output saturated, clamped to +-int_clamp (anti-windup)
//   F   = M_o(Xddot_d - Xddot) + B_o(Xdot_d - Xdot) + K_o e_d + K_p e + K_v e' + K_i integral
//   tau = rnea(q, v, a_hat) + J^T F, clamped to +-tau_limit
//
// Usage: law <config.txt> <mode> where mode is "check" (run every input sample once from reset and
// print every tau as JSON) or "time <warmup> <cycles> [<warmup_ns>]" (print per-cycle times in ns
// as JSON; the warm-up runs at least <warmup> cycles and at least <warmup_ns> ns).
// Config (whitespace separated): model_path nq nv m pose(0|1) rows[m] frame_id sensor_id
// dt f_c max_dt Mo[m] Bo[m] Ko[m] Kp[m] Kv[m] Ki[m] int_clamp[m] tau_limit[nv] n_samples
// then n_samples x (q[nq] v[nv] wrench[6]).

#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/spatial.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

namespace pin = pinocchio;
using Eigen::Index;
using Eigen::MatrixXd;
using Eigen::VectorXd;

struct Law {
  pin::Model model;
  pin::Data data;
  int nq = 0, nv = 0, m = 0;
  bool pose = false;
  std::vector<int> rows;
  pin::FrameIndex fid = 0, sid = 0;
  double cutoff_hz = 0.0, max_dt = 0.0;
  VectorXd Mo, Bo, Ko, Kp, Kv, Ki, int_clamp, tau_limit;
  // state and preallocated buffers
  VectorXd v_prev, a_hat, delta, delta_dot, delta_ddot, integral, x_d, xd_d, xdd_d;
  Eigen::Matrix3d R_d;
  VectorXd e_d, e, e_dot, xdot, xddot, f_e, F, tau;
  pin::Data::Matrix6x J6;
  MatrixXd J;
  bool saturated = false;

  void allocate() {
    data = pin::Data(model);
    auto z = [](int n) { return VectorXd::Zero(n); };
    v_prev = z(nv); a_hat = z(nv); tau = z(nv);
    delta = z(m); delta_dot = z(m); delta_ddot = z(m); integral = z(m);
    x_d = z(m); xd_d = z(m); xdd_d = z(m); e_d = z(m); e = z(m); e_dot = z(m);
    xdot = z(m); xddot = z(m); f_e = z(m); F = z(m);
    J6 = pin::Data::Matrix6x::Zero(6, nv);
    J = MatrixXd::Zero(m, nv);
    R_d.setIdentity();
  }

  void reset(const VectorXd& q, const VectorXd& v) {
    pin::forwardKinematics(model, data, q);
    const pin::SE3& oMf = pin::updateFramePlacement(model, data, fid);
    for (int i = 0; i < m; ++i)
      if (rows[i] < 3) x_d[i] = oMf.translation()[rows[i]];
    R_d = oMf.rotation();
    delta.setZero(); delta_dot.setZero(); integral.setZero(); a_hat.setZero();
    v_prev = v;
    saturated = false;
  }

  const VectorXd& update(const VectorXd& q, const VectorXd& v, const pin::Force::Vector6& w,
                         double dt) {
    double h = 0.0;
    if (dt > 0.0) {
      h = dt < max_dt ? dt : max_dt;
      const double alpha = 1.0 - std::exp(-2.0 * M_PI * cutoff_hz * dt);
      a_hat += alpha * ((v - v_prev) / dt - a_hat);
    }
    v_prev = v;

    pin::forwardKinematics(model, data, q, v, a_hat);
    pin::computeJointJacobians(model, data);
    const pin::SE3& oMf = pin::updateFramePlacement(model, data, fid);
    const pin::SE3& oMs = (sid == fid) ? oMf : pin::updateFramePlacement(model, data, sid);
    pin::getFrameJacobian(model, data, fid, pin::LOCAL_WORLD_ALIGNED, J6);
    const pin::Motion acc =
        pin::getFrameClassicalAcceleration(model, data, fid, pin::LOCAL_WORLD_ALIGNED);
    Eigen::Matrix<double, 6, 1> fw;
    fw.head<3>().noalias() = oMs.rotation() * w.head<3>();
    fw.tail<3>().noalias() = oMs.rotation() * w.tail<3>();
    if (pose && sid != fid)
      fw.tail<3>() += (oMs.translation() - oMf.translation()).cross(fw.head<3>());

    for (int i = 0; i < m; ++i) {
      const int r = rows[i];
      J.row(i) = J6.row(r);
      f_e[i] = fw[r];
      xddot[i] = (r < 3) ? acc.linear()[r] : acc.angular()[r - 3];
    }
    xdot.noalias() = J * v;
    // eq. 6: virtual reference X_m = X_d + delta, semi-implicit Euler
    if (h > 0.0) {
      delta_ddot = (f_e - Bo.cwiseProduct(delta_dot) - Ko.cwiseProduct(delta)).cwiseQuotient(Mo);
      delta_dot += h * delta_ddot;
      delta += h * delta_dot;
    }
    for (int i = 0; i < m; ++i) {
      const int r = rows[i];
      if (r < 3) {
        e_d[i] = x_d[i] - oMf.translation()[r];
        e[i] = e_d[i] + delta[i];
      }
    }
    if (pose) {
      const Eigen::Matrix3d RdRt = R_d * oMf.rotation().transpose();
      e_d.tail<3>() = pin::log3(RdRt);
      const Eigen::Vector3d d_rot = delta.tail<3>();
      e.tail<3>() = pin::log3((pin::exp3(d_rot) * RdRt).eval());
    }
    e_dot = xd_d + delta_dot - xdot;
    if (h > 0.0 && !saturated) {
      integral += h * e;
      integral = integral.cwiseMax(-int_clamp).cwiseMin(int_clamp);
    }
    F = Mo.cwiseProduct(xdd_d - xddot) + Bo.cwiseProduct(xd_d - xdot) + Ko.cwiseProduct(e_d) +
        Kp.cwiseProduct(e) + Kv.cwiseProduct(e_dot) + Ki.cwiseProduct(integral);
    tau = pin::rnea(model, data, q, v, a_hat);
    tau.noalias() += J.transpose() * F;
    saturated = (tau.array().abs() > tau_limit.array()).any();
    if (saturated) tau = tau.cwiseMax(-tau_limit).cwiseMin(tau_limit);
    return tau;
  }
};

static VectorXd read_vec(std::istream& in, int n) {
  VectorXd x(n);
  for (int i = 0; i < n; ++i) in >> x[i];
  return x;
}

int main(int argc, char** argv) {
  if (argc < 3) {
    std::fprintf(stderr, "usage: %s config.txt check|time <warmup> <cycles>\n", argv[0]);
    return 2;
  }
  std::ifstream in(argv[1]);
  if (!in) {
    std::fprintf(stderr, "cannot open %s\n", argv[1]);
    return 2;
  }
  Law law;
  std::string model_path;
  int pose = 0;
  in >> model_path >> law.nq >> law.nv >> law.m >> pose;
  law.pose = pose != 0;
  law.rows.resize(law.m);
  for (int i = 0; i < law.m; ++i) in >> law.rows[i];
  in >> law.fid >> law.sid >> std::ws;
  double dt = 0.0;
  in >> dt >> law.cutoff_hz >> law.max_dt;
  law.Mo = read_vec(in, law.m); law.Bo = read_vec(in, law.m); law.Ko = read_vec(in, law.m);
  law.Kp = read_vec(in, law.m); law.Kv = read_vec(in, law.m); law.Ki = read_vec(in, law.m);
  law.int_clamp = read_vec(in, law.m);
  law.tau_limit = read_vec(in, law.nv);
  int n_samples = 0;
  in >> n_samples;
  std::vector<VectorXd> qs, vs;
  std::vector<pin::Force::Vector6> ws;
  for (int k = 0; k < n_samples; ++k) {
    qs.push_back(read_vec(in, law.nq));
    vs.push_back(read_vec(in, law.nv));
    pin::Force::Vector6 w = read_vec(in, 6);
    ws.push_back(w);
  }
  if (!in || n_samples < 1) {
    std::fprintf(stderr, "malformed config %s\n", argv[1]);
    return 2;
  }
  law.model.loadFromBinary(model_path);
  if (law.model.nq != law.nq || law.model.nv != law.nv) {
    std::fprintf(stderr, "model size mismatch\n");
    return 2;
  }
  law.allocate();
  law.reset(qs[0], vs[0]);

  const std::string mode = argv[2];
  std::printf("{");
  if (mode == "check") {
    std::printf("\"tau\": [");
    for (int k = 0; k < n_samples; ++k) {
      const VectorXd& tau = law.update(qs[k], vs[k], ws[k], k == 0 ? 0.0 : dt);
      std::printf("%s[", k ? "," : "");
      for (int i = 0; i < law.nv; ++i) std::printf("%s%.17g", i ? "," : "", tau[i]);
      std::printf("]");
    }
    std::printf("]");
  } else if (mode == "time" && argc >= 5) {
    const long warmup = std::stol(argv[3]);
    const long cycles = std::stol(argv[4]);
    const auto warm_for = std::chrono::nanoseconds(argc >= 6 ? std::stoll(argv[5]) : 0);
    std::vector<long long> ns(static_cast<size_t>(cycles));
    double sink = 0.0;
    long k = 0;
    const auto warm_start = std::chrono::steady_clock::now();
    for (long i = 0; i < warmup || std::chrono::steady_clock::now() - warm_start < warm_for;
         ++i, ++k) {
      const size_t s = static_cast<size_t>(k % n_samples);
      sink += law.update(qs[s], vs[s], ws[s], i == 0 ? 0.0 : dt)[0];
    }
    for (long i = 0; i < cycles; ++i, ++k) {
      const size_t s = static_cast<size_t>(k % n_samples);
      const auto t0 = std::chrono::steady_clock::now();
      const VectorXd& tau = law.update(qs[s], vs[s], ws[s], dt);
      const auto t1 = std::chrono::steady_clock::now();
      sink += tau[0];
      ns[static_cast<size_t>(i)] =
          std::chrono::duration_cast<std::chrono::nanoseconds>(t1 - t0).count();
    }
    // The timer's own cost: the median of empty intervals (two now() calls back to back).
    std::vector<long long> empty(10000);
    for (auto& x : empty) {
      const auto t0 = std::chrono::steady_clock::now();
      const auto t1 = std::chrono::steady_clock::now();
      x = std::chrono::duration_cast<std::chrono::nanoseconds>(t1 - t0).count();
    }
    std::nth_element(empty.begin(), empty.begin() + empty.size() / 2, empty.end());
    std::printf("\"clock_ns\": %lld, ", empty[empty.size() / 2]);
    std::printf("\"sink\": %.17g, \"ns\": [", sink);
    for (long i = 0; i < cycles; ++i) std::printf("%s%lld", i ? "," : "", ns[static_cast<size_t>(i)]);
    std::printf("]");
  } else {
    std::fprintf(stderr, "unknown mode\n");
    return 2;
  }
  std::printf("}\n");
  return 0;
}
