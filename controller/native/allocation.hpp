// The torque allocation of controller/allocation.py (TorqueAllocator.allocate), natively: the box
// of the torque and torque-rate limits, clipping, or the direction-first distortion QP solved with
// proxsuite's C++ API (the solver the Python allocator calls through its binding). Its own
// translation unit (allocation.cpp: proxsuite's headers take as long to compile as Pinocchio's, so
// the two build side by side); this interface holds only Eigen.
#pragma once

#include <Eigen/Core>

#include <memory>
#include <vector>

struct AllocParams {
  bool qp = true;
  std::vector<double> rate;    // per-joint torque-rate limit [N·m/s]; empty: none
  std::vector<double> weight;  // per-task-axis weight W
  double regularization = 1e-3, direction_weight = 0.01, eps_abs = 1e-9;
  int max_iter = 100, max_iter_in = 20;
  bool warm_start = true;
};

// AllocationStatus of the last call (the Python status object reads these fields).
struct AllocStatus {
  bool saturated = false, rate_limited = false, used_qp = false, solver_ok = true;
  long long iterations = 0;
};

class Allocation {
 public:
  Allocation(int nv, int m, AllocParams params);
  ~Allocation();
  // TorqueAllocator.allocate(cmd, J, Minv, tau_prev, dt, out=out, xdd_cmd=xdd) on finite inputs:
  // J (m, nv) and Minv (nv, nv) row-major, lim/nlim the box ±τ̄, `active` (nv bytes) the joints
  // on a bound. Returns 0 (the command was feasible: out = cmd), 1 (changed: saturated) or -1
  // (J M⁻¹ not finite: nothing written to out).
  int allocate(const double* cmd, const double* J, const double* Minv, const double* tau_prev,
               double dt, const double* lim, const double* nlim, const double* xdd, double* out,
               unsigned char* active, AllocStatus& st);
  // TorqueAllocator.reset: the next QP starts cold (not real-time: it rebuilds the solver).
  void reset();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl;
};
