// Native cycle of controller.law.ImpedanceController.update (SPEC §2, eqs. 2-6), on the Pinocchio
// of the `pin` wheel, bound with nanobind. Built on first use by controller/native/__init__.py.
//
// The native object owns nothing the Python object exposes: at construction it is handed the
// controller's own numpy buffers (the cycle block [â, v_prev, τ, J, z, F], its saved copy, the gain
// rows, the mode-ramp rows, the integral bounds, R_d, the torque limits, the joint-space gains and
// q_posture) and works on them in place, so every Python property (x, x_d, x_m, error, integral,
// task_force, task_jacobian, compensator_gains ...) and every Python lifecycle method (reset,
// set_mode, set_target, set_torque_limit) stays right. It keeps its own pin::Data (the model comes
// over by saveToBinary/loadFromBinary: there is no C++ access to a Python pin.Model).
//
// One cycle, in the order of ImpedanceController._step (comments there):
//   â ← (1 − α) â + (α/dt)(v − v_prev); forwardKinematics(q, v, â); computeJointJacobians;
//   J = getFrameJacobian(LWA);
//   Ẍ, Ẋ = J v, X; F_e in world axes (pose: + lever arm); finite check of z; δ (semi-implicit
//   Euler of eq. 6); log-map correction; mode ramp; ∫e (anti-windup: frozen while saturated,
//   clamped); F = H z; τ = rnea + Jᵀ F − D v + K_q (q_posture ⊖ q) (K_q: nv springs or an
//   nv × nv matrix); finite check; clip.
// Status codes: 0 free, 1 saturated (τ clipped), 2 z non-finite, 3 τ non-finite (the caller
// raises the named error and puts the saved cycle block back), 4 (checked_update) an input the
// fast checks do not pass: nothing changed, the caller runs the Python checks.

#include <pinocchio/multibody.hpp>
#include <pinocchio/serialization.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/spatial.hpp>

#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include "allocation.hpp"
#include "schedule.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <ctime>
#include <memory>
#include <string>
#include <vector>

namespace nb = nanobind;
namespace pin = pinocchio;
using Eigen::Index;

using Buf = nb::ndarray<double, nb::c_contig, nb::device::cpu>;
using In1 = nb::ndarray<const double, nb::ndim<1>, nb::device::cpu>;
using Mask = nb::ndarray<uint8_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

// z blocks (controller/law.py): [Ẍ, Ẋ, X, F_e, δ, δ̇, ∫e, Ẍ_d, Ẋ_d, X_d, c]
enum { Z_ACC, Z_VEL, Z_POS, Z_FEXT, Z_DEL, Z_DELV, Z_INT, Z_ACCD, Z_VELD, Z_POSD, Z_CORR, NZ };

struct Native {
  pin::Model model;
  pin::Data data;
  int nq = 0, nv = 0, n = 0, npos = 0;
  bool pose = false, damping_on = false, posture_on = false;
  std::vector<int> pos_axes, rows;
  pin::FrameIndex fid = 0, sid = 0;
  double filter_rate = 0.0, max_dt = 0.0, switch_time = 0.0, blend = 1.0;
  std::vector<double> m, b, k;  // M_o, B_o, K_o per task axis
  // shared numpy buffers (owned by the Python controller; the handles keep them alive)
  Buf cycle_b, saved_b, gain_b, from_b, to_b, imax_b, imin_b, Rd_b, lim_b, nlim_b, damp_b, kq_b,
      qpost_b;
  double *cycle = nullptr, *saved = nullptr, *a_hat, *v_prev, *tau, *J, *z, *force;
  size_t cycle_size = 0;
  // the input checks of controller.checks.StateCheck.check (the fast path; any doubt: status 4)
  double max_q2 = 0.0, max_v2 = 0.0, max_w2 = 0.0, unit_tol = 0.0;
  bool unit_parts = false;
  // the controller's bookkeeping (properties of the Python object while the native cycle runs)
  bool ready = false, saturated = false;
  bool busy = false;  // a native loop (native_loop.hpp) runs this cycle: update goes to the glue
  long long cycles = 0;
  // the glue: the controller (a reference cycle the garbage collector sees: tp_traverse below),
  // its slow path and refusal (module functions), the read-only torque view update returns
  nb::object owner, slow_fn, refused_fn, tau_view;
  // the gain schedule (schedule=): its state in the GainSchedule's buffer, the base compensator
  // rows and integral bound the scale multiplies (the controller's _gc, _imax_base), the scale
  // in effect (the controller's _scale_now) and the state saved at the start of the cycle
  bool sched_on = false;
  Schedule sched;
  Buf sched_b, sched_saved_b, gcbase_b, imaxbase_b;
  double scale_now = 1.0;
  // the torque allocation (allocation=): τ_cmd, τ_prev, Ẍ_cmd and M⁻¹ in the controller's
  // buffers, the status's `active` mask; the status's flags here (glue: properties)
  std::unique_ptr<Allocation> alloc;
  AllocStatus ast;
  Buf cmd_b, prev_b, xdd_b, minv_b;
  Mask active_b;
  pin::Data data_minv;
  // own buffers
  Eigen::VectorXd q, v, tmp, t2, ws;
  pin::Data::Matrix6x J6;
  Eigen::Matrix<double, 6, 1> w;

  Native(const std::string& model_path, int n_, bool pose_, std::vector<int> pos_axes_,
         std::vector<int> rows_, int fid_, int sid_, double filter_rate_, double max_dt_,
         double switch_time_, std::vector<double> m_, std::vector<double> b_,
         std::vector<double> k_, bool damping_on_, bool posture_on_, Buf cycle_, Buf saved_,
         Buf gain_, Buf from_, Buf to_, Buf imax_, Buf imin_, Buf Rd_, Buf lim_, Buf nlim_,
         Buf damp_, Buf kq_, Buf qpost_)
      : n(n_), pose(pose_), damping_on(damping_on_), posture_on(posture_on_),
        pos_axes(std::move(pos_axes_)), rows(std::move(rows_)), fid(fid_), sid(sid_),
        filter_rate(filter_rate_), max_dt(max_dt_), switch_time(switch_time_), m(std::move(m_)),
        b(std::move(b_)), k(std::move(k_)), cycle_b(cycle_), saved_b(saved_), gain_b(gain_),
        from_b(from_), to_b(to_), imax_b(imax_), imin_b(imin_), Rd_b(Rd_), lim_b(lim_),
        nlim_b(nlim_), damp_b(damp_), kq_b(kq_), qpost_b(qpost_) {
    model.loadFromBinary(model_path);
    data = pin::Data(model);
    nq = model.nq;
    nv = model.nv;
    npos = static_cast<int>(pos_axes.size());
    const size_t want = static_cast<size_t>(3 * nv + n * nv + NZ * n + n);
    if (cycle_b.size() != want || saved_b.size() != want || gain_b.size() != size_t(6 * n) ||
        from_b.size() != size_t(3 * n) || to_b.size() != size_t(3 * n) ||
        imax_b.size() != size_t(n) || imin_b.size() != size_t(n) || Rd_b.size() != 9 ||
        lim_b.size() != size_t(nv) || nlim_b.size() != size_t(nv) ||
        damp_b.size() != size_t(nv) || qpost_b.size() != size_t(nq) ||
        (kq_b.size() != size_t(nv) && kq_b.size() != size_t(nv) * size_t(nv)) ||
        int(rows.size()) != n || m.size() != size_t(n) || b.size() != size_t(n) ||
        k.size() != size_t(n))
      throw std::invalid_argument("impedance_native: buffer sizes do not match the model/task");
    cycle_size = want;
    cycle = cycle_b.data();
    saved = saved_b.data();
    a_hat = cycle;
    v_prev = a_hat + nv;
    tau = v_prev + nv;
    J = tau + nv;  // (n, nv) row-major
    z = J + n * nv;
    force = z + NZ * n;
    q = Eigen::VectorXd::Zero(nq);
    v = Eigen::VectorXd::Zero(nv);
    tmp = Eigen::VectorXd::Zero(nv);
    t2 = Eigen::VectorXd::Zero(nv);
    ws = Eigen::VectorXd::Zero(6);
    J6 = pin::Data::Matrix6x::Zero(6, nv);
  }

  double* zb(int block) { return z + block * n; }

  static void read(const In1& a, Eigen::VectorXd& out) {
    const double* p = a.data();
    const int64_t s = a.stride(0);
    for (Index i = 0; i < out.size(); ++i) out[i] = p[i * s];
  }

  void set_checks(double max_q, double max_v, double max_w, bool unit, double tol) {
    max_q2 = max_q * max_q;
    max_v2 = max_v * max_v;
    max_w2 = max_w * max_w;
    unit_parts = unit;
    unit_tol = tol;
  }

  static double norm2(const Eigen::VectorXd& x) { return x.squaredNorm(); }

  void set_schedule(const std::vector<double>& params, Buf state, Buf saved_state, Buf gcbase,
                    Buf imaxbase) {
    if (state.size() != Schedule::SIZE || saved_state.size() != Schedule::SIZE ||
        gcbase.size() != size_t(3 * n) || imaxbase.size() != size_t(n))
      throw std::invalid_argument("impedance_native: schedule buffer sizes");
    sched_b = state;
    sched_saved_b = saved_state;
    gcbase_b = gcbase;
    imaxbase_b = imaxbase;
    sched.set(params, sched_b.data());
    sched_on = true;
  }

  void set_allocation(bool qp, std::vector<double> rate, std::vector<double> weight,
                      double regularization, double direction_weight, double eps_abs,
                      int max_iter, int max_iter_in, bool warm_start, Buf cmd, Buf prev, Buf xdd,
                      Buf minv, Mask active) {
    if (cmd.size() != size_t(nv) || prev.size() != size_t(nv) || xdd.size() != size_t(n) ||
        minv.size() != size_t(nv * nv) || active.size() != size_t(nv))
      throw std::invalid_argument("impedance_native: allocation buffer sizes");
    AllocParams p;
    p.qp = qp;
    p.rate = std::move(rate);
    p.weight = std::move(weight);
    p.regularization = regularization;
    p.direction_weight = direction_weight;
    p.eps_abs = eps_abs;
    p.max_iter = max_iter;
    p.max_iter_in = max_iter_in;
    p.warm_start = warm_start;
    alloc = std::make_unique<Allocation>(nv, n, std::move(p));
    cmd_b = cmd;
    prev_b = prev;
    xdd_b = xdd;
    minv_b = minv;
    active_b = active;
    data_minv = pin::Data(model);
  }

  void alloc_reset() {
    if (alloc) alloc->reset();
  }

  // ImpedanceController._scale_gains: effective rows s · base, integral bound limit / (s K_i).
  void scale_gains() {
    double* gain = gain_b.data() + 3 * n;
    const double* base = gcbase_b.data();
    for (int i = 0; i < 3 * n; ++i) gain[i] = base[i] * scale_now;
    double *imax = imax_b.data(), *imin = imin_b.data();
    const double *ibase = imaxbase_b.data(), inv = 1.0 / scale_now;
    for (int i = 0; i < n; ++i) {
      imax[i] = ibase[i] * inv;
      imin[i] = -imax[i];
    }
  }

  // ImpedanceController._apply_schedule: the schedule on |F_e| (position axes); bumpless in
  // the integral term (s_old K_i ∫e_old = s_new K_i ∫e_new).
  void apply_schedule(double h) {
    const double* f = zb(Z_FEXT);
    double ff = 0.0;
    for (int i = 0; i < npos; ++i) ff += f[i] * f[i];
    const double s_new = sched.update(std::sqrt(ff), h);
    if (s_new != scale_now) {
      const double r = scale_now / s_new;
      double* integ = zb(Z_INT);
      for (int i = 0; i < n; ++i) integ[i] *= r;
      scale_now = s_new;
      scale_gains();
    }
  }

  // What a refused cycle changed, put back (ImpedanceController._refuse, for the native loop,
  // which has no Python to call): the cycle block, the mode ramp's rows, the schedule.
  void roll_back(double blend0, double scale0) {
    std::memcpy(cycle, saved, cycle_size * sizeof(double));
    double* gc = (sched_on ? gcbase_b.data() : gain_b.data() + 3 * n);
    if (blend != blend0) {
      blend = blend0;
      const double *from = from_b.data(), *to = to_b.data();
      for (int i = 0; i < 3 * n; ++i) gc[i] = (to[i] - from[i]) * blend0 + from[i];
    }
    if (sched_on) {
      std::memcpy(sched.s, sched_saved_b.data(), Schedule::SIZE * sizeof(double));
      scale_now = scale0;
      scale_gains();
    }
  }

  // StateCheck.check, then the cycle. Status 4: something the fast check does not accept (a
  // wrong type, dtype, shape, bound, a non-float dt ...): nothing has changed, and the caller
  // runs the Python check, which raises naming the field (or accepts: then `update` runs).
  // A 1-D native-endian aligned float64 ndarray (exactly np.ndarray) of size n, read into out
  // through NumPy's C API (a few ns; nanobind's ndarray caster costs far more per argument).
  static bool take(PyObject* o, Eigen::VectorXd& out) {
    if (Py_TYPE(o) != &PyArray_Type) return false;
    PyArrayObject* a = reinterpret_cast<PyArrayObject*>(o);
    if (PyArray_TYPE(a) != NPY_DOUBLE || PyArray_NDIM(a) != 1 || !PyArray_ISNOTSWAPPED(a) ||
        !PyArray_ISALIGNED(a) || PyArray_DIM(a, 0) != out.size())
      return false;
    const npy_intp stride = PyArray_STRIDE(a, 0);
    if (stride % npy_intp(sizeof(double)) != 0) return false;
    const double* p = static_cast<const double*>(PyArray_DATA(a));
    const npy_intp s = stride / npy_intp(sizeof(double));
    for (Index i = 0; i < out.size(); ++i) out[i] = p[i * s];
    return true;
  }

  // The fast checks of StateCheck.check on the inputs already read into q, v, ws (a period
  // already known finite >= 0): 4 if they do not pass (nothing changed), else the cycle's status.
  int checked_cycle(double dt) {
    if (!(norm2(q) <= max_q2 && norm2(v) <= max_v2 && norm2(ws) <= max_w2)) return 4;
    if (unit_parts && !pin::isNormalized(model, q, unit_tol)) return 4;
    for (int i = 0; i < 6; ++i) w[i] = ws[i];
    return cycle_on_inputs(dt, blend, saturated);
  }

  // A period the fast path takes: a float (or subclass: np.float64) or an exact int, finite >= 0.
  static bool take_dt(PyObject* d, double& dt) {
    if (!(PyFloat_Check(d) || PyLong_CheckExact(d))) return false;
    dt = PyFloat_AsDouble(d);
    if (dt == -1.0 && PyErr_Occurred()) {
      PyErr_Clear();
      return false;
    }
    return std::isfinite(dt) && dt >= 0.0;
  }

  int checked_update(nb::handle q_h, nb::handle v_h, nb::handle w_h, nb::handle dt_h) {
    double dt = 0.0;
    if (!take(q_h.ptr(), q) || !take(v_h.ptr(), v) || !take(w_h.ptr(), ws) ||
        !take_dt(dt_h.ptr(), dt))
      return 4;
    return checked_cycle(dt);
  }

  // ImpedanceController.update itself (bound as the controller's `update`): the checks, the
  // cycle and the bookkeeping (saturated, cycles, the ramp's blend) here, the preallocated
  // read-only torque view returned. Anything the fast checks do not take, and a refused cycle,
  // go to the Python glue (controller/native/glue.py), which raises naming the field.
  nb::object step(nb::handle q_h, nb::handle v_h, nb::handle w_h, nb::handle dt_h) {
    if (!ready || busy) return slow_fn(owner, q_h, v_h, w_h, dt_h);
    const double blend0 = blend, scale0 = scale_now;
    const int status = checked_update(q_h, v_h, w_h, dt_h);
    if (status == 4) return slow_fn(owner, q_h, v_h, w_h, dt_h);
    return finish(status, blend0, scale0);
  }

  // The cycle on inputs the Python checks accepted (the glue's slow path).
  nb::object checked_step(const In1& q_in, const In1& v_in, const In1& w_in, double dt) {
    const double blend0 = blend, scale0 = scale_now;
    return finish(update(q_in, v_in, w_in, dt, blend, saturated), blend0, scale0);
  }

  nb::object finish(int status, double blend0, double scale0) {
    if (status > 1) {
      refused_fn(owner, status, blend0, scale0);  // raises InvalidStateError
      throw std::runtime_error("impedance_native: the refused cycle did not raise");
    }
    saturated = status == 1;
    ++cycles;
    return tau_view;
  }

  // Profiling only (not the hot path): `reps` cycles in a tight C++ loop on one input, as the
  // C++ floor times itself; returns the median ns per cycle of `blocks` blocks. The state moves
  // on (call reset afterwards).
  double time_cycles(nb::handle q_h, nb::handle v_h, nb::handle w_h, double dt, int reps,
                     int blocks) {
    std::vector<double> med;
    for (int b = 0; b < blocks; ++b) {
      std::vector<int64_t> ns(size_t(reps > 0 ? reps : 1));
      for (auto& x : ns) {
        timespec t0, t1;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        checked_update(q_h, v_h, w_h, nb::float_(dt));
        clock_gettime(CLOCK_MONOTONIC, &t1);
        x = (t1.tv_sec - t0.tv_sec) * 1000000000LL + (t1.tv_nsec - t0.tv_nsec);
      }
      std::nth_element(ns.begin(), ns.begin() + ns.size() / 2, ns.end());
      med.push_back(double(ns[ns.size() / 2]));
    }
    std::nth_element(med.begin(), med.begin() + med.size() / 2, med.end());
    return med[med.size() / 2];
  }

  void set_glue(nb::object owner_ref, nb::object slow, nb::object refused, nb::object view) {
    owner = std::move(owner_ref);
    slow_fn = std::move(slow);
    refused_fn = std::move(refused);
    tau_view = std::move(view);
  }

  int update(const In1& q_in, const In1& v_in, const In1& w_in, double dt, double blend_in,
             bool saturated_in) {
    if (q_in.shape(0) != size_t(nq) || v_in.shape(0) != size_t(nv) || w_in.shape(0) != 6)
      throw std::invalid_argument("impedance_native: q, v, wrench sizes");
    read(q_in, q);
    read(v_in, v);
    {
      const double* p = w_in.data();
      const int64_t s = w_in.stride(0);
      for (int i = 0; i < 6; ++i) w[i] = p[i * s];
    }
    return cycle_on_inputs(dt, blend_in, saturated_in);
  }

  // The cycle on q, v, w (already read and checked).
  int cycle_on_inputs(double dt, double blend_in, bool saturated) {
    blend = blend_in;
    std::memcpy(saved, cycle, cycle_size * sizeof(double));
    if (sched_on) std::memcpy(sched_saved_b.data(), sched.s, Schedule::SIZE * sizeof(double));
    double* gain = gain_b.data();

    double h = 0.0;
    if (dt > 0.0) {
      h = dt < max_dt ? dt : max_dt;
      const double alpha = 1.0 - std::exp(filter_rate * dt);
      const double c = alpha / dt, keep = 1.0 - alpha;
      for (int i = 0; i < nv; ++i) a_hat[i] = a_hat[i] * keep + (v[i] - v_prev[i]) * c;
    }
    for (int i = 0; i < nv; ++i) v_prev[i] = v[i];

    Eigen::Map<Eigen::VectorXd> a_map(a_hat, nv);
    pin::forwardKinematics(model, data, q, v, a_map);
    // As the C++ floor: the joint Jacobians from forwardKinematics' placements (no second pass
    // over the chain), then the frame's (J6 is fully written: no reset needed).
    pin::computeJointJacobians(model, data);
    pin::updateFramePlacement(model, data, fid);
    pin::getFrameJacobian(model, data, fid, pin::LOCAL_WORLD_ALIGNED, J6);
    if (sid != fid) pin::updateFramePlacement(model, data, sid);
    const pin::Motion acc =
        pin::getFrameClassicalAcceleration(model, data, fid, pin::LOCAL_WORLD_ALIGNED);
    const pin::SE3& oMf = data.oMf[fid];
    const pin::SE3& oMs = data.oMf[sid];
    double *zacc = zb(Z_ACC), *zvel = zb(Z_VEL), *zpos = zb(Z_POS), *fext = zb(Z_FEXT);
    for (int i = 0; i < n; ++i) {
      const int r = rows[i];
      for (int j = 0; j < nv; ++j) J[i * nv + j] = J6(r, j);
      zacc[i] = r < 3 ? acc.linear()[r] : acc.angular()[r - 3];
    }
    for (int i = 0; i < npos; ++i) zpos[i] = oMf.translation()[pos_axes[i]];
    for (int i = 0; i < n; ++i) {
      double s = 0.0;
      for (int j = 0; j < nv; ++j) s += J[i * nv + j] * v[j];
      zvel[i] = s;
    }
    const Eigen::Matrix3d& Rs = oMs.rotation();
    Eigen::Matrix<double, 6, 1> ww;
    ww.head<3>().noalias() = Rs * w.head<3>();
    Eigen::Matrix3d R_err;
    Eigen::Vector3d eps;
    if (pose) {
      ww.tail<3>().noalias() = Rs * w.tail<3>();
      if (sid != fid) {
        const Eigen::Vector3d r = oMs.translation() - oMf.translation();
        const double fx = ww[0], fy = ww[1], fz = ww[2];
        ww[3] += r[1] * fz - r[2] * fy;
        ww[4] += r[2] * fx - r[0] * fz;
        ww[5] += r[0] * fy - r[1] * fx;
      }
      for (int i = 0; i < 6; ++i) fext[i] = ww[i];
      Eigen::Map<Eigen::Matrix<double, 3, 3, Eigen::RowMajor>> R_d(Rd_b.data());
      R_err.noalias() = R_d * oMf.rotation().transpose();
      eps = pin::log3(R_err);
      for (int i = 0; i < 3; ++i) zpos[3 + i] = -eps[i];
    } else {
      for (int i = 0; i < npos; ++i) fext[i] = ww[pos_axes[i]];
    }
    for (int i = 0; i < NZ * n; ++i)
      if (!std::isfinite(z[i])) return 2;

    double *del = zb(Z_DEL), *delv = zb(Z_DELV), *integ = zb(Z_INT), *corr = zb(Z_CORR);
    const double *accd = zb(Z_ACCD), *veld = zb(Z_VELD), *posd = zb(Z_POSD);
    if (h > 0.0) {
      for (int i = 0; i < n; ++i) {
        const double dd = fext[i] * (1.0 / m[i]) + del[i] * (-k[i] / m[i]) + delv[i] * (-b[i] / m[i]);
        delv[i] += dd * h;
        del[i] += delv[i] * h;
      }
    }
    if (pose) {
      const Eigen::Vector3d d_rot(del[3], del[4], del[5]);
      const Eigen::Matrix3d Rm = pin::exp3(d_rot) * R_err;
      const Eigen::Vector3d c = pin::log3(Rm);
      for (int i = 0; i < 3; ++i) corr[3 + i] = (c[i] - d_rot[i]) - eps[i];
    }
    // the base K_p, K_v, K_i rows: without a schedule the gain rows themselves
    double* gc = sched_on ? gcbase_b.data() : gain + 3 * n;
    if (h > 0.0) {
      if (blend < 1.0) {
        const double s = std::min(1.0, blend + h / switch_time);
        blend = s;
        const double *from = from_b.data(), *to = to_b.data();
        for (int i = 0; i < 3 * n; ++i) gc[i] = (to[i] - from[i]) * s + from[i];
        if (s >= 1.0) {
          bool any_ki = false;
          for (int i = 0; i < n; ++i) any_ki |= to[2 * n + i] > 0.0;
          if (!any_ki)
            for (int i = 0; i < n; ++i) integ[i] = 0.0;
        }
        if (sched_on) scale_gains();
      }
      if (sched_on) apply_schedule(h);
      bool ki_on = false;
      for (int i = 0; i < n; ++i) ki_on |= gain[5 * n + i] != 0.0;
      if (ki_on && !saturated) {
        const double *imax = imax_b.data(), *imin = imin_b.data();
        for (int i = 0; i < n; ++i) {
          const double e = ((-zpos[i] + del[i]) + posd[i]) + corr[i];
          double x = integ[i] + e * h;
          x = std::min(x, imax[i]);
          integ[i] = std::max(x, imin[i]);
        }
      }
    }
    const double *kp = gain + 3 * n, *kv = gain + 4 * n, *ki = gain + 5 * n;
    for (int i = 0; i < n; ++i) {
      force[i] = (-m[i]) * zacc[i] + (-b[i] - kv[i]) * zvel[i] + (-k[i] - kp[i]) * zpos[i] +
                 kp[i] * del[i] + kv[i] * delv[i] + ki[i] * integ[i] + m[i] * accd[i] +
                 (b[i] + kv[i]) * veld[i] + (k[i] + kp[i]) * posd[i] + kp[i] * corr[i];
    }
    pin::rnea(model, data, q, v, a_map);
    for (int j = 0; j < nv; ++j) {
      double s = 0.0;
      for (int i = 0; i < n; ++i) s += force[i] * J[i * nv + j];
      tau[j] = s + data.tau[j];
    }
    if (damping_on) {
      const double* d = damp_b.data();
      for (int j = 0; j < nv; ++j) tau[j] -= d[j] * v[j];
    }
    if (posture_on) {
      Eigen::Map<const Eigen::VectorXd> qp(qpost_b.data(), nq);
      pin::difference(model, q, qp, tmp);
      const double* kq = kq_b.data();
      if (kq_b.size() == size_t(nv)) {  // one spring per joint
        for (int j = 0; j < nv; ++j) tau[j] += tmp[j] * kq[j];
      } else {  // a symmetric (nv, nv) matrix, row-major
        for (int j = 0; j < nv; ++j) {
          double s = 0.0;
          for (int i = 0; i < nv; ++i) s += kq[j * nv + i] * tmp[i];
          tau[j] += s;
        }
      }
    }
    double ss = 0.0;
    for (int j = 0; j < nv; ++j) ss += tau[j] * tau[j];
    if (!std::isfinite(ss)) return 3;
    if (alloc) return allocate(dt);
    const double *lim = lim_b.data(), *nlim = nlim_b.data();
    bool sat = false;
    for (int j = 0; j < nv; ++j) sat |= std::abs(tau[j]) - lim[j] > 0.0;
    if (sat)
      for (int j = 0; j < nv; ++j) tau[j] = std::max(std::min(tau[j], lim[j]), nlim[j]);
    return sat ? 1 : 0;
  }

  // ImpedanceController._allocate: τ from the allocator, Ẍ_cmd = Ẍ + J M̂⁻¹ (τ_cmd − rnea + Jᵀ F_e)
  // for its direction-first QP. Status 0/1 (saturated), 5 (J M⁻¹ not finite), 6 (a non-finite τ).
  int allocate(double dt) {
    double *cmd = cmd_b.data(), *prev = prev_b.data(), *xdd = xdd_b.data(), *Minv = minv_b.data();
    for (int j = 0; j < nv; ++j) cmd[j] = tau[j];
    pin::computeMinverse(model, data_minv, q);
    for (int i = 0; i < nv; ++i)
      for (int j = 0; j < nv; ++j) Minv[i * nv + j] = i <= j ? data_minv.Minv(i, j) : data_minv.Minv(j, i);
    const double* fext = zb(Z_FEXT);
    for (int j = 0; j < nv; ++j) {
      double s = 0.0;
      for (int i = 0; i < n; ++i) s += fext[i] * J[i * nv + j];
      tmp[j] = (cmd[j] - data.tau[j]) + s;
    }
    for (int j = 0; j < nv; ++j) {
      double s = 0.0;
      for (int k = 0; k < nv; ++k) s += Minv[j * nv + k] * tmp[k];
      t2[j] = s;  // M̂⁻¹ (τ_cmd − rnea + Jᵀ F_e)
    }
    const double* zacc = zb(Z_ACC);
    for (int i = 0; i < n; ++i) {
      double x = 0.0;
      for (int j = 0; j < nv; ++j) x += J[i * nv + j] * t2[j];
      xdd[i] = x + zacc[i];
    }
    const int r = alloc->allocate(cmd, J, Minv, prev, dt, lim_b.data(), nlim_b.data(), xdd,
                                  tau, active_b.data(), ast);
    if (r < 0) return 5;
    double ss = 0.0;
    for (int j = 0; j < nv; ++j) ss += tau[j] * tau[j];
    if (!std::isfinite(ss)) return 6;
    for (int j = 0; j < nv; ++j) prev[j] = tau[j];
    return ast.saturated ? 1 : 0;
  }

  std::vector<double> rnea_tau() const {
    return std::vector<double>(data.tau.data(), data.tau.data() + nv);
  }
};

#include "bindings.hpp"
