// Native TorqueAllocator.allocate (controller/allocation.py; the maths in its module docstring),
// in the order of the Python allocator so that the two agree to rounding. Compiled apart from
// the cycle (proxsuite's headers are as slow to compile as Pinocchio's) and linked into the same
// extension.

#include "allocation.hpp"

#include <proxsuite/proxqp/dense/dense.hpp>

#include <algorithm>
#include <cmath>
#include <stdexcept>

namespace qp = proxsuite::proxqp;
using Eigen::MatrixXd;
using Eigen::VectorXd;

struct Allocation::Impl {
  int nv, m;
  AllocParams p;
  std::vector<double> w_sqrt;
  MatrixXd A, WA, H;
  VectorXd lo, hi, g, dlo, dhi, u, r;
  qp::dense::QP<double> solver;
  bool initialised = false;

  Impl(int nv_, int m_, AllocParams params)
      : nv(nv_), m(m_), p(std::move(params)), A(m_, nv_), WA(m_, nv_), H(nv_, nv_), lo(nv_),
        hi(nv_), g(VectorXd::Zero(nv_)), dlo(nv_), dhi(nv_), u(m_), r(nv_), solver(make()) {
    if (int(p.weight.size()) != m || !(p.rate.empty() || int(p.rate.size()) == nv))
      throw std::invalid_argument("impedance_native: allocation weight/rate sizes");
    for (double x : p.weight) w_sqrt.push_back(std::sqrt(x));
  }

  // TorqueAllocator._make_qp: nv variables, box constraints only, the allocator's settings.
  qp::dense::QP<double> make() const {
    qp::dense::QP<double> s(nv, 0, 0, true, qp::HessianType::Dense, qp::DenseBackend::Automatic);
    s.settings.eps_abs = p.eps_abs;
    s.settings.eps_rel = 0.0;
    s.settings.max_iter = p.max_iter;
    s.settings.max_iter_in = p.max_iter_in;
    s.settings.verbose = false;
    s.settings.initial_guess = p.warm_start ? qp::InitialGuessStatus::WARM_START_WITH_PREVIOUS_RESULT
                                            : qp::InitialGuessStatus::NO_INITIAL_GUESS;
    return s;
  }

  static double clip(double x, double a, double b) { return std::min(std::max(x, a), b); }

  // TorqueAllocator.bounds
  void bounds(const double* tau_prev, double dt, const double* lim, const double* nlim,
              AllocStatus& st) {
    st.rate_limited = false;
    if (!p.rate.empty() && dt > 0.0) {
      bool narrowed = false;
      for (int j = 0; j < nv; ++j) {
        const double step = p.rate[j] * dt;
        lo[j] = clip(tau_prev[j] - step, nlim[j], lim[j]);
        hi[j] = clip(tau_prev[j] + step, nlim[j], lim[j]);
        narrowed |= lo[j] > nlim[j] || hi[j] < lim[j];
      }
      st.rate_limited = narrowed;
    } else {
      for (int j = 0; j < nv; ++j) {
        lo[j] = nlim[j];
        hi[j] = lim[j];
      }
    }
  }

  // TorqueAllocator._solve_qp: -1 if J M⁻¹ is not finite, else 1 (out written).
  int solve(const double* cmd, const double* J, const double* Minv, const double* xdd,
            double* out, AllocStatus& st) {
    for (int i = 0; i < m; ++i)
      for (int j = 0; j < nv; ++j) {
        double s = 0.0;
        for (int k = 0; k < nv; ++k) s += J[i * nv + k] * Minv[k * nv + j];
        A(i, j) = s;  // A = J M⁻¹
        WA(i, j) = s * p.weight[i];
      }
    for (int a = 0; a < nv; ++a)
      for (int b = 0; b < nv; ++b) {
        double s = 0.0;
        for (int i = 0; i < m; ++i) s += A(i, a) * WA(i, b);
        H(a, b) = s;  // H = Aᵀ W A
      }
    // Direction first: H −= (1 − ρ) (Aᵀ W^½ û)(Aᵀ W^½ û)ᵀ, û = W^½ Ẍ_cmd / |W^½ Ẍ_cmd|.
    double un = 0.0;
    for (int i = 0; i < m; ++i) {
      u[i] = w_sqrt[i] * xdd[i];
      un += u[i] * u[i];
    }
    un = std::sqrt(un);
    if (un > 0.0 && std::isfinite(un)) {
      const double inv = 1.0 / un;
      for (int i = 0; i < m; ++i) u[i] = (u[i] * inv) * w_sqrt[i];
      for (int j = 0; j < nv; ++j) {
        double s = 0.0;
        for (int i = 0; i < m; ++i) s += u[i] * A(i, j);
        r[j] = s;
      }
      const double keep = 1.0 - p.direction_weight;
      for (int a = 0; a < nv; ++a)
        for (int b = 0; b < nv; ++b) H(a, b) -= (r[a] * r[b]) * keep;
    }
    double trace = 0.0;
    for (int j = 0; j < nv; ++j) trace += H(j, j);
    if (!std::isfinite(trace)) return -1;
    const double scale = trace > 0.0 ? trace / nv : 1.0;
    for (int j = 0; j < nv; ++j) H(j, j) += p.regularization * scale;
    H *= 1.0 / (scale * (1.0 + p.regularization));  // mean diagonal -> 1
    for (int j = 0; j < nv; ++j) {
      dlo[j] = lo[j] - cmd[j];
      dhi[j] = hi[j] - cmd[j];
    }
    if (!initialised) {
      solver.init(H, g, proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt,
                  proxsuite::nullopt, proxsuite::nullopt, dlo, dhi);
      initialised = true;
    } else {
      solver.update(H, proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt,
                    proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt, dlo, dhi);
    }
    solver.solve();
    const auto& info = solver.results.info;
    st.used_qp = true;
    st.iterations = info.iter;
    st.solver_ok = info.status == qp::QPSolverOutput::PROXQP_SOLVED;
    const VectorXd& x = solver.results.x;
    for (int j = 0; j < nv; ++j)
      out[j] = clip(st.solver_ok ? cmd[j] + x[j] : cmd[j], lo[j], hi[j]);
    return 1;
  }
};

Allocation::Allocation(int nv, int m, AllocParams params)
    : impl(std::make_unique<Impl>(nv, m, std::move(params))) {}

Allocation::~Allocation() = default;

void Allocation::reset() {
  impl->solver = impl->make();
  impl->initialised = false;
}

int Allocation::allocate(const double* cmd, const double* J, const double* Minv,
                         const double* tau_prev, double dt, const double* lim,
                         const double* nlim, const double* xdd, double* out,
                         unsigned char* active, AllocStatus& st) {
  Impl& a = *impl;
  const int nv = a.nv;
  st.used_qp = false;
  st.iterations = 0;
  st.solver_ok = true;
  a.bounds(tau_prev, dt, lim, nlim, st);
  bool any = false;
  for (int j = 0; j < nv; ++j) {
    active[j] = cmd[j] < a.lo[j] || cmd[j] > a.hi[j];
    any |= active[j] != 0;
  }
  if (!any) {
    for (int j = 0; j < nv; ++j) out[j] = cmd[j];
    st.saturated = false;
    return 0;
  }
  st.saturated = true;
  if (!a.p.qp) {
    for (int j = 0; j < nv; ++j) out[j] = Impl::clip(cmd[j], a.lo[j], a.hi[j]);
    return 1;
  }
  if (a.solve(cmd, J, Minv, xdd, out, st) < 0) return -1;
  // The active set of the result (on a bound, to the solver's resolution).
  double top = lim[0];
  for (int j = 1; j < nv; ++j) top = std::max(top, lim[j]);
  const double tol = 1e-9 * (1.0 + top);
  for (int j = 0; j < nv; ++j) active[j] = out[j] - a.lo[j] <= tol || a.hi[j] - out[j] <= tol;
  return 1;
}
