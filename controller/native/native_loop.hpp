// The native loop runner (issue 12, "the loop path"): the fixed-period control loop in a native
// thread that never takes the GIL. Included by impedance_native.cpp (after struct Native).
//
// Per cycle, in the order of rt/loop.py's ControlLoop._run:
//   clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, deadline) (or to deadline - busy-wait, then a
//     spin onto it) -> wake; measured period
//   read the state (the shm block's seqlock, rt/shm.py, or a replayed sequence)
//   watchdog checks (non-finite state, a stale sequence number, an arm-side fault status, the
//     command echo) -> Native::checked_cycle (the controller's checks and cycle)
//   the torque's checks (finite, within the watchdog's limit)
//   write the command (seqlock: seq, flags, tau); record (SPSC ring); consecutive misses
//   advance the deadline by the overrun policy (skip / catch_up, as rt.loop.PeriodicSchedule).
// After the first fault the stop is category 0 whatever the fault: the brake flag and zero torque
// on an arm with brakes; without brakes a joint spring-damper about the last trusted q plus the
// model's gravity there (gravity alone while the sample is not trusted), clipped to the limit.
//
// Records go through a lock-free single-producer (the loop thread) single-consumer (Python's
// drain) ring: the producer never waits; a full ring drops the record and counts it.

#include "joint_stop.hpp"
#include "monitors.hpp"
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <limits>
#include <thread>

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <time.h>

#include <pinocchio/algorithm/rnea.hpp>

namespace nloop {

inline int64_t now_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

inline void sleep_until(int64_t t) {
  timespec ts;
  ts.tv_sec = t / 1000000000LL;
  ts.tv_nsec = t % 1000000000LL;
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

// Sleep until busy_ns before t, then spin on the clock onto t (rt.clock.MonotonicClock's
// busy-wait tail): a wake-up up to busy_ns late costs nothing at the deadline.
inline void wait_until(int64_t t, int64_t busy_ns) {
  if (busy_ns <= 0) return sleep_until(t);
  if (now_ns() < t - busy_ns) sleep_until(t - busy_ns);
  while (now_ns() < t) {
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#endif
  }
}

inline uint64_t load_acq(const uint64_t* p) { return __atomic_load_n(p, __ATOMIC_ACQUIRE); }

// Fault codes (rt.native_loop.FAULTS names them with rt.watchdog.FaultReason's values).
enum Fault {
  F_STALE = 1, F_NONFINITE_STATE, F_NONFINITE_TORQUE, F_TORQUE_LIMIT, F_DEADLINE_MISSES,
  F_DRIVER, F_CONTROLLER, F_MISMATCH, F_READ_FAILED, F_ENCODER = M_ENCODER,
  F_FORCE_RANGE = M_FORCE_RANGE, F_FORCE_STUCK = M_FORCE_STUCK
};
// Record integer fields.
enum { R_CYCLE, R_DEADLINE, R_WAKE, R_DONE, R_SEQ, R_STATUS, R_SKIPPED, R_FLAGS, NRI };
// Record flags.
enum { RF_MISSED = 1, RF_FAULTED = 2, RF_BRAKE = 4, RF_STALE_READ = 8 };

struct FaultRec {
  int code;
  int64_t cycle;
  double t, a, b;
};

struct Loop {
  Native* c;           // the controller's native cycle (its owner keeps it alive)
  nb::object c_ref;    // ... and the Python handle that does
  int nq, nv, nextra;
  // schedule
  int64_t period_ns = 1000000, t0_ns = 0, max_cycles = -1, busy_ns = 0;
  bool catch_up = false;
  // watchdog
  int stale_cycles = 10, max_misses = 5, hold_cycles = -1;
  std::vector<double> wd_limit;  // the watchdog's torque limit
  bool has_brakes = true;
  // the stop of an arm without brakes, and what it starts from
  JointStopN jstop;
  std::vector<double> v_good, tau_static;
  bool have_static = false;
  double t_static = 0.0, t_stop = 0.0, static_time_s = 0.2;
  // real time
  int fifo = 0, cpu = -1;
  // source: shm block (state_off / cmd_off: byte offsets of the seqlock regions) or replay
  uint8_t* shm = nullptr;
  nb::object shm_ref;
  int64_t state_off = 0, cmd_off = 0, n_state = 0;
  int i_t = 0, i_seq = 1, i_status = 2, i_cmd_seq = 3, i_q = 7, i_tau_applied = 0, i_extra = 0;
  int c_seq = 0, c_flags = 1, c_tau = 2, flag_brake = 4;
  double* sent = nullptr;  // the driver's echo ring (depth x nv), written as ShmDriver.write does
  nb::object sent_ref;
  int echo_depth = 64;
  int64_t cmd_seq = 0;
  int brake_flag = 0;
  std::vector<double> replay;  // rows of q, v, wrench
  int64_t n_replay = 0;
  // the ring
  size_t cap = 0, nrd = 0;
  std::vector<int64_t> ring_i;
  std::vector<double> ring_d;
  alignas(64) std::atomic<uint64_t> head{0};
  alignas(64) std::atomic<uint64_t> tail{0};
  alignas(64) uint64_t tail_cache = 0;
  std::atomic<uint64_t> dropped{0};
  // run state
  std::thread th;
  std::atomic<bool> stop_req{false}, running{false};
  int64_t cycles = 0, misses = 0, skipped = 0, read_failures = 0;
  std::string stop_reason, rt_note;
  bool fifo_ok = false;
  std::vector<FaultRec> faults;
  // the sensor monitors (rt.monitors.MonitoredWatchdog's latching checks)
  SensorMonitors mon;
  // work buffers
  std::vector<double> st, tau_out, q_hold;
  bool have_trusted = false;

  Loop(nb::object ctrl, Native* c_, size_t capacity, int nextra_)
      : c(c_), c_ref(std::move(ctrl)), nq(c_->nq), nv(c_->nv), nextra(nextra_) {
    cap = 1;
    while (cap < capacity) cap <<= 1;
    nrd = size_t(2 + nv + nextra);
    ring_i.assign(cap * NRI, 0);
    ring_d.assign(cap * nrd, 0.0);
    wd_limit.assign(nv, std::numeric_limits<double>::infinity());
    tau_out.assign(nv, 0.0);
    q_hold.assign(nq, 0.0);
    mon.prev_q.assign(nq, 0.0);
    v_good.assign(nv, 0.0);
    tau_static.assign(nv, 0.0);
    faults.reserve(16);  // no allocation in the cycle, even at a fault
  }
  ~Loop() {
    stop_req = true;
    if (th.joinable()) th.join();
    c->busy = false;
  }

  void set_shm(nb::object holder, uintptr_t addr, int64_t st_off, int64_t n_st, int64_t c_off,
               std::vector<int> idx, nb::object sent_arr, uintptr_t sent_addr, int depth,
               int64_t seq0, int brake0) {
    shm_ref = std::move(holder);
    shm = reinterpret_cast<uint8_t*>(addr);
    state_off = st_off;
    n_state = n_st;
    cmd_off = c_off;
    if (idx.size() != 12) throw std::invalid_argument("set_shm: 12 layout indices");
    i_t = idx[0], i_seq = idx[1], i_status = idx[2], i_cmd_seq = idx[3], i_q = idx[4];
    i_tau_applied = idx[5], i_extra = idx[6], c_seq = idx[7], c_flags = idx[8], c_tau = idx[9];
    flag_brake = idx[10], has_brakes = idx[11] != 0;
    sent_ref = std::move(sent_arr);
    sent = reinterpret_cast<double*>(sent_addr);
    echo_depth = depth;
    cmd_seq = seq0;
    brake_flag = brake0;
    st.assign(size_t(n_state), 0.0);
    st[i_seq] = -1.0;
  }

  void detach_shm() {
    if (running.load()) throw std::runtime_error("detach_shm while the loop runs");
    shm = nullptr;
    shm_ref.reset();
    sent = nullptr;
    sent_ref.reset();
  }

  void set_replay(const nb::ndarray<const double, nb::ndim<2>, nb::c_contig>& rows) {
    if (rows.shape(1) != size_t(nq + nv + 6))
      throw std::invalid_argument("set_replay: rows of q, v, wrench");
    n_replay = int64_t(rows.shape(0));
    replay.assign(rows.data(), rows.data() + rows.size());
    shm = nullptr;
    has_brakes = false;  // a replay is an arm without brakes: the stop's torques are recorded
    i_t = 0, i_seq = 1, i_status = 2, i_q = 3, nextra = 0;
    st.assign(size_t(3 + nq + nv + 6), 0.0);
    st[i_seq] = -1.0;
  }

  // -- the state ------------------------------------------------------------------------------
  bool read_state(int64_t k) {
    if (shm == nullptr) {
      const double* row = replay.data() + (k % n_replay) * (nq + nv + 6);
      std::memcpy(st.data() + i_q, row, sizeof(double) * size_t(nq + nv + 6));
      st[i_t] = double(k) * double(period_ns) * 1e-9;
      st[i_seq] = double(k);
      st[i_status] = 0.0;
      return true;
    }
    const uint64_t* ver = reinterpret_cast<const uint64_t*>(shm + state_off);
    const uint64_t* pay = ver + 1;
    uint64_t* out = reinterpret_cast<uint64_t*>(st.data());
    for (int tries = 0; tries < 1000; ++tries) {
      const uint64_t v1 = load_acq(ver);
      if (v1 & 1u) continue;
      for (int64_t i = 0; i < n_state; ++i) out[i] = __atomic_load_n(pay + i, __ATOMIC_RELAXED);
      __atomic_thread_fence(__ATOMIC_ACQUIRE);
      if (__atomic_load_n(ver, __ATOMIC_RELAXED) == v1) return true;
    }
    return false;  // the previous sample stays (its sequence number then counts as stale)
  }

  void write_command(const double* tau) {
    if (shm == nullptr) return;
    ++cmd_seq;
    double* s = sent + (cmd_seq % echo_depth) * nv;
    for (int j = 0; j < nv; ++j) s[j] = tau[j];
    uint64_t* ver = reinterpret_cast<uint64_t*>(shm + cmd_off);
    double* pay = reinterpret_cast<double*>(ver + 1);
    const uint64_t v = __atomic_load_n(ver, __ATOMIC_RELAXED);
    __atomic_store_n(ver, v + 1, __ATOMIC_RELAXED);
    __atomic_thread_fence(__ATOMIC_RELEASE);
    pay[c_seq] = double(cmd_seq);
    pay[c_flags] = double(brake_flag);
    for (int j = 0; j < nv; ++j) pay[c_tau + j] = tau[j];
    __atomic_store_n(ver, v + 2, __ATOMIC_RELEASE);
  }

  // -- the watchdog ---------------------------------------------------------------------------
  void fault(int code, int64_t cycle, double a, double b) {
    for (const FaultRec& f : faults)
      if (f.code == code) return;  // each reason recorded once, as rt.watchdog
    if (faults.size() < 16) faults.push_back({code, cycle, st[i_t], a, b});
  }
  bool faulted() const { return !faults.empty(); }

  bool state_finite() const {
    double s = st[i_t];
    for (int i = 0; i < nq + nv + 6; ++i) s += st[i_q + i] * 0.0;
    return std::isfinite(s);
  }

  void check_echo(int64_t cycle) {
    if (shm == nullptr) return;
    const int64_t seq = int64_t(st[i_cmd_seq]);
    if (seq <= 0) return;
    if (seq > cmd_seq) {
      fault(F_MISMATCH, cycle, double(seq), double(cmd_seq));
      return;
    }
    if (seq <= cmd_seq - echo_depth) return;
    const double* s = sent + (seq % echo_depth) * nv;
    for (int j = 0; j < nv; ++j)
      if (st[i_tau_applied + j] != s[j]) {
        fault(F_MISMATCH, cycle, double(seq), double(j));
        return;
      }
  }

  // The stop: on an arm with brakes category 0 (the brake flag, zero torque); without them the
  // controlled stop and hold of JointStop from the last trusted sample (rt.watchdog's choice for
  // a category-0 fault on such an arm), zero torque if no sample was ever trusted.
  void safe_torque(bool trusted) {
    if (has_brakes || !jstop.started) {
      if (has_brakes) brake_flag = flag_brake;
      std::fill(tau_out.begin(), tau_out.end(), 0.0);
      return;
    }
    const double t = st[i_t];
    double dt = std::isfinite(t) && std::isfinite(t_stop) ? t - t_stop : 0.0;
    dt = std::min(std::max(dt, 0.0), 0.05);  // a stale or reordered sample does not advance it
    if (std::isfinite(t)) t_stop = t;
    if (trusted)
      jstop.torque(st.data() + i_q, st.data() + i_q + nq, dt, tau_out.data());
    else
      jstop.hold_torque(dt, tau_out.data());
  }

  void begin_stop() {
    if (has_brakes || !have_trusted) return;
    jstop.start(q_hold.data(), v_good.data(), have_static ? tau_static.data() : nullptr);
    t_stop = st[i_t];
  }

  // rt.watchdog's static load estimate: the written torque through a first-order low-pass of
  // time constant STATIC_LOAD_TIME_S on the arm's clock.
  void low_pass(double t) {
    const double dt = t - t_static;
    t_static = t;
    if (!have_static) {
      for (int j = 0; j < nv; ++j) tau_static[j] = tau_out[j];
      have_static = true;
      return;
    }
    if (!(dt > 0.0)) return;
    const double a = dt / (static_time_s + dt);
    for (int j = 0; j < nv; ++j) tau_static[j] += (tau_out[j] - tau_static[j]) * a;
  }

  // -- one cycle ------------------------------------------------------------------------------
  // Returns the record flags; tau_out holds the torque written.
  int cycle_body(int64_t k, double dt, int64_t& last_seq, int64_t& unchanged, int& ctrl_status) {
    const bool was_faulted = faulted();
    if (!read_state(k)) ++read_failures;
    const bool finite = state_finite();
    const int64_t seq = int64_t(st[i_seq]);
    if (!finite) fault(F_NONFINITE_STATE, k, 0.0, 0.0);
    if (seq == last_seq) {
      if (++unchanged >= stale_cycles) fault(F_STALE, k, double(seq), double(unchanged));
    } else {
      unchanged = 0;
      last_seq = seq;
    }
    if (st[i_status] != 0.0) fault(F_DRIVER, k, st[i_status], 0.0);
    else if (!faulted()) check_echo(k);
    bool suspect = false;
    if (finite && seq >= 0) {
      Monitored found[3];
      const int n = mon.check(st.data() + i_q, nq, nv, st[i_t], seq, found, &suspect);
      for (int i = 0; i < n; ++i) fault(found[i].code, k, found[i].a, found[i].b);
    }
    const bool trusted = finite && unchanged == 0 && seq >= 0 && !suspect;
    ctrl_status = -1;
    if (!faulted() && seq >= 0) {
      for (int i = 0; i < nq; ++i) c->q[i] = st[i_q + i];
      for (int i = 0; i < nv; ++i) c->v[i] = st[i_q + nq + i];
      for (int i = 0; i < 6; ++i) c->ws[i] = st[i_q + nq + nv + i];
      const double blend0 = c->blend, scale0 = c->scale_now;
      ctrl_status = c->checked_cycle(dt);
      if (ctrl_status > 1) {  // refused: put the cycle back, as the Python law does
        c->roll_back(blend0, scale0);
        fault(F_CONTROLLER, k, double(ctrl_status), 0.0);
      } else {
        c->saturated = ctrl_status == 1;
        ++c->cycles;
        double ss = 0.0;
        int over = -1;
        for (int j = 0; j < nv; ++j) {
          ss += c->tau[j] * c->tau[j];
          if (over < 0 && std::abs(c->tau[j]) > wd_limit[j]) over = j;
        }
        if (!std::isfinite(ss)) fault(F_NONFINITE_TORQUE, k, 0.0, 0.0);
        else if (over >= 0) fault(F_TORQUE_LIMIT, k, double(over), c->tau[over]);
        for (int j = 0; j < nv; ++j) tau_out[j] = c->tau[j];
      }
      if (trusted) {
        for (int i = 0; i < nq; ++i) q_hold[i] = st[i_q + i];
        for (int j = 0; j < nv; ++j) v_good[j] = st[i_q + nq + j];
        have_trusted = true;
      }
    }
    if (faulted()) {
      if (!was_faulted) begin_stop();
      safe_torque(trusted);
    } else if (seq >= 0 && ctrl_status >= 0) {
      low_pass(st[i_t]);  // the controller's torque, accepted and written
    } else if (seq < 0) {
      std::fill(tau_out.begin(), tau_out.end(), 0.0);
    }
    write_command(tau_out.data());
    int flags = 0;
    if (faulted()) flags |= RF_FAULTED;
    if (brake_flag) flags |= RF_BRAKE;
    if (unchanged > 0) flags |= RF_STALE_READ;
    return flags;
  }

  void push(const int64_t* ri, double dt) {
    const uint64_t h = head.load(std::memory_order_relaxed);
    if (h - tail_cache >= cap) {
      tail_cache = tail.load(std::memory_order_acquire);
      if (h - tail_cache >= cap) {
        dropped.fetch_add(1, std::memory_order_relaxed);
        return;
      }
    }
    const size_t s = size_t(h & (cap - 1));
    std::memcpy(&ring_i[s * NRI], ri, sizeof(int64_t) * NRI);
    double* d = &ring_d[s * nrd];
    d[0] = dt;
    d[1] = st[i_t];
    for (int j = 0; j < nv; ++j) d[2 + j] = tau_out[j];
    for (int j = 0; j < nextra; ++j) d[2 + nv + j] = st[i_extra + j];
    head.store(h + 1, std::memory_order_release);
  }

  void apply_realtime() {
    rt_note.clear();
    if (cpu >= 0) {
      cpu_set_t set;
      CPU_ZERO(&set);
      CPU_SET(cpu, &set);
      const int rc = pthread_setaffinity_np(pthread_self(), sizeof(set), &set);
      if (rc != 0) rt_note += std::string("CPU affinity refused: ") + std::strerror(rc) + "; ";
    }
    fifo_ok = false;
    if (fifo > 0) {
      sched_param sp{};
      sp.sched_priority = fifo;
      const int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
      fifo_ok = rc == 0;
      if (rc != 0)
        rt_note += std::string("SCHED_FIFO ") + std::to_string(fifo) + " refused (" +
                   std::strerror(rc) + "): the loop thread runs under SCHED_OTHER; ";
    }
  }

  void body() {
    apply_realtime();
    int64_t last_seq = -2, unchanged = 0, consec = 0, hold = 0, prev_wake = -1;
    int64_t k = 0;
    int64_t index = 0;
    // Deadline 0 where asked, or (the thread's start-up, mlockall's page-ins, took longer) the
    // first point of that grid after now: the phase to the arm server's cycle is kept.
    int64_t t0 = t0_ns > 0 ? t0_ns : now_ns();
    const int64_t start = now_ns();
    if (t0 < start) t0 += ((start - t0) / period_ns + 1) * period_ns;
    int64_t ri[NRI];
    while (true) {
      const int64_t deadline = t0 + index * period_ns;
      wait_until(deadline, busy_ns);
      const int64_t wake = now_ns();
      const double dt = prev_wake < 0 ? 0.0 : double(wake - prev_wake) * 1e-9;
      prev_wake = wake;
      int ctrl_status = -1;
      const int flags0 = cycle_body(k, dt, last_seq, unchanged, ctrl_status);
      const int64_t done = now_ns();
      const bool missed = done > deadline + period_ns;
      ++cycles;
      if (missed) {
        ++misses;
        ++consec;
      } else {
        consec = 0;
      }
      if (max_misses > 0 && consec >= max_misses) fault(F_DEADLINE_MISSES, k, double(consec), 0);
      // the schedule (rt.loop.PeriodicSchedule.advance)
      ++index;
      int64_t skip = 0;
      if (!catch_up) {
        const int64_t late = done - (t0 + index * period_ns);
        if (late > 0) skip = (late + period_ns - 1) / period_ns;
        index += skip;
        skipped += skip;
      }
      ri[R_CYCLE] = k, ri[R_DEADLINE] = deadline, ri[R_WAKE] = wake, ri[R_DONE] = done;
      ri[R_SEQ] = int64_t(st[i_seq]), ri[R_STATUS] = ctrl_status, ri[R_SKIPPED] = skip;
      ri[R_FLAGS] = flags0 | (missed ? RF_MISSED : 0);
      push(ri, dt);
      ++k;
      if (faulted()) {
        if (hold_cycles >= 0 && hold >= hold_cycles) {
          stop_reason = "fault";
          break;
        }
        ++hold;
      }
      if (max_cycles >= 0 && k >= max_cycles) {
        stop_reason = "max_cycles";
        break;
      }
      if (stop_req.load(std::memory_order_relaxed)) {
        stop_reason = "stopped";
        break;
      }
    }
    running.store(false, std::memory_order_release);
  }

  // -- Python's side --------------------------------------------------------------------------
  void start(int64_t max_cycles_, int64_t t0) {
    if (running.load()) throw std::runtime_error("the native loop is already running");
    if (th.joinable()) th.join();
    if (shm == nullptr && n_replay == 0) throw std::runtime_error("no state source (set_shm)");
    if (c->busy) throw std::runtime_error("the controller is in use by another native loop");
    if (!c->ready) throw std::runtime_error("call reset(q, v) on the controller first");
    max_cycles = max_cycles_;
    t0_ns = t0;
    cycles = misses = skipped = read_failures = 0;
    faults.clear();
    stop_reason.clear();
    have_trusted = false;
    have_static = false;
    jstop.started = false;
    mon.reset();  // the monitors' memory, as MonitoredWatchdog.reset
    stop_req = false;
    c->busy = true;
    running = true;
    th = std::thread([this] { body(); });
  }

  void stop() { stop_req = true; }

  void join() {
    if (th.joinable()) {
      nb::gil_scoped_release nogil;
      th.join();
    }
    c->busy = false;
  }

  bool is_running() const { return running.load(std::memory_order_acquire); }

  // Copy up to out_i.shape(0) records into (k, 8) int64 and (k, 2 + nv + nextra) float64.
  size_t drain(nb::ndarray<int64_t, nb::ndim<2>, nb::c_contig> oi,
               nb::ndarray<double, nb::ndim<2>, nb::c_contig> od) {
    if (oi.shape(1) != size_t(NRI) || od.shape(1) != nrd || od.shape(0) != oi.shape(0))
      throw std::invalid_argument("drain: (k, 8) int64 and (k, 2 + nv + extra) float64");
    const uint64_t t = tail.load(std::memory_order_relaxed);
    const uint64_t h = head.load(std::memory_order_acquire);
    const size_t n = std::min<size_t>(size_t(h - t), oi.shape(0));
    for (size_t r = 0; r < n; ++r) {
      const size_t s = size_t((t + r) & (cap - 1));
      std::memcpy(oi.data() + r * NRI, &ring_i[s * NRI], sizeof(int64_t) * NRI);
      std::memcpy(od.data() + r * nrd, &ring_d[s * nrd], sizeof(double) * nrd);
    }
    tail.store(t + n, std::memory_order_release);
    return n;
  }

  std::vector<std::vector<double>> fault_list() const {
    std::vector<std::vector<double>> out;
    for (const FaultRec& f : faults) out.push_back({double(f.code), double(f.cycle), f.t, f.a, f.b});
    return out;
  }

  void set_schedule(int64_t period, bool catch_up_, int64_t busy) {
    if (period < 1000) throw std::invalid_argument("period below 1 µs");
    if (busy < 0 || busy >= period) throw std::invalid_argument("busy-wait outside [0, period)");
    period_ns = period;
    catch_up = catch_up_;
    busy_ns = busy;
  }

  void set_watchdog(int stale, int max_misses_, int hold, std::vector<double> limit) {
    if (int(limit.size()) != nv) throw std::invalid_argument("watchdog limit: nv values");
    stale_cycles = stale;
    max_misses = max_misses_;
    hold_cycles = hold;
    wd_limit = std::move(limit);
  }

  // JointStop's gains (StopGains' six values), its torque limit and STATIC_LOAD_TIME_S.
  void set_stop(std::vector<double> gains, std::vector<double> limit, double static_time) {
    if (gains.size() != 6 || int(limit.size()) != nv)
      throw std::invalid_argument("set_stop: 6 gains, nv limits");
    jstop.configure(c->model, gains, limit);
    static_time_s = static_time;
  }

  void set_monitors(double force_range, int64_t stuck, double jump, double period_s) {
    mon.range = force_range;
    mon.stuck = stuck;
    mon.jump = jump;
    mon.period = period_s;
  }

  void set_realtime(int fifo_, int cpu_) {
    fifo = fifo_;
    cpu = cpu_;
  }
};

}  // namespace nloop

inline void bind_loop(nb::module_& mod) {
  using nloop::Loop;
  nb::class_<Loop>(mod, "Loop")
      .def("__init__",
           [](Loop* self, nb::object ctrl, size_t capacity, int nextra) {
             new (self) Loop(ctrl, nb::cast<Native*>(ctrl), capacity, nextra);
           })
      .def("set_shm", &Loop::set_shm)
      .def("set_replay", &Loop::set_replay)
      .def("detach_shm", &Loop::detach_shm)
      .def("set_schedule", &Loop::set_schedule)
      .def("set_watchdog", &Loop::set_watchdog)
      .def("set_realtime", &Loop::set_realtime)
      .def("set_monitors", &Loop::set_monitors)
      .def("set_stop", &Loop::set_stop)
      .def("start", &Loop::start)
      .def("stop", &Loop::stop)
      .def("join", &Loop::join)
      .def("drain", &Loop::drain)
      .def("fault_list", &Loop::fault_list)
      .def_prop_ro("running", &Loop::is_running)
      .def_ro("cycles", &Loop::cycles)
      .def_ro("misses", &Loop::misses)
      .def_ro("skipped", &Loop::skipped)
      .def_ro("read_failures", &Loop::read_failures)
      .def_ro("stop_reason", &Loop::stop_reason)
      .def_ro("rt_note", &Loop::rt_note)
      .def_ro("fifo_ok", &Loop::fifo_ok)
      .def_ro("cmd_seq", &Loop::cmd_seq)
      .def_ro("brake_flag", &Loop::brake_flag)
      .def_ro("record_width", &Loop::nrd)
      .def_prop_ro("dropped", [](const Loop& l) { return l.dropped.load(); });
}
