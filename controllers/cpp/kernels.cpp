// Native kernels of the controller blocks (controllers/*.py) and of cosim's small blocks,
// on the same SOA core, behind the C ABI of controllers/cpp/soacosim_kernel.h, so that the
// native engine steps a whole diagram without a call into Python per block and step.
//
// Each kernel reproduces its Python block *exactly* as the Python master drives it (the
// master turns the blocks' own input validation off and checks every signal's finiteness
// itself): the same floating-point operations in the same order, so a native run's log
// equals the Python master's. Where the Python block calls numpy's dot product (BLAS), the
// kernel repeats the summation order of the BLAS kernel for the small sizes involved (see
// dot_row below); where it calls the SOA core or the compiled ACTC step, the kernel calls the
// same C++ code. A failure sets the message the Python block's ValueError carries
// ("block 'inner': input 'u'[0] is not finite (nan)"); nothing throws across the C ABI.
//
// No allocation per step: every workspace is sized at construction.
#include <nanobind/nanobind.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <dlfcn.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <exception>
#include <limits>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "actc_core.hpp"
#include "kernel_handle.hpp"
#include "nb_support.hpp"
#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace soacosim {
namespace {

using soa::MatX;
using soa::VecX;
using Vec = std::vector<double>;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

// numpy prints a non-finite float64 as nan, inf or -inf (the Python blocks' messages).
std::string py_float(double v) {
  if (std::isnan(v)) return "nan";
  if (std::isinf(v)) return v > 0 ? "inf" : "-inf";
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// ------------------------------------------------------------------ the kernel base
class Base {
 public:
  virtual ~Base() = default;
  virtual void reset(double /*t0*/) {}
  // false with error_ set: a failure (the Python block would raise ValueError)
  virtual bool outputs(double t, const double* const* in, double* const* out,
                       uint64_t ports) = 0;
  virtual bool update(double /*t*/, const double* const* /*in*/) { return true; }
  virtual bool has_update() const { return false; }
  // The observable state for cosim.core.native_kernels.sync_back (not on the per-step path).
  virtual std::vector<Vec> state() const { return {}; }

  std::string name;                     // the block's name, for messages
  std::vector<std::string> in_names;    // input ports, in the block's order
  std::vector<int> in_widths, out_widths;
  std::string error;

 protected:
  void ports_like(const std::vector<std::string>& names, const std::vector<int>& widths,
                  const std::vector<int>& outs) {
    in_names = names;
    in_widths = widths;
    out_widths = outs;
  }
  // BlockBase.check_inputs's message for the first non-finite input in port order
  // (controllers/_ports.py); false so callers can `return fail_inputs(in)`.
  bool fail_inputs(const double* const* in) {
    for (size_t p = 0; p < in_names.size(); ++p)
      for (int i = 0; i < in_widths[p]; ++i)
        if (!std::isfinite(in[p][i])) {
          error = "block '" + name + "': input '" + in_names[p] + "'[" + std::to_string(i) +
                  "] is not finite (" + py_float(in[p][i]) + ")";
          return false;
        }
    error = "block '" + name + "': evaluation failed";
    return false;
  }
  static bool all_finite(const double* x, int n) {
    for (int i = 0; i < n; ++i)
      if (!std::isfinite(x[i])) return false;
    return true;
  }
};

// --- the C ABI trampolines (never throw)
int k_reset(void* self, double t0) {
  auto* b = static_cast<Base*>(self);
  try {
    b->reset(t0);
    return 0;
  } catch (const std::exception& e) {
    b->error = e.what();
  } catch (...) {
    b->error = "unknown C++ exception";
  }
  return 1;
}

int k_outputs(void* self, double t, const double* const* in, double* const* out,
              uint64_t ports) {
  auto* b = static_cast<Base*>(self);
  try {
    return b->outputs(t, in, out, ports) ? 0 : 1;
  } catch (const std::exception& e) {
    b->error = e.what();
  } catch (...) {
    b->error = "unknown C++ exception";
  }
  return 1;
}

int k_update(void* self, double t, const double* const* in) {
  auto* b = static_cast<Base*>(self);
  try {
    return b->update(t, in) ? 0 : 1;
  } catch (const std::exception& e) {
    b->error = e.what();
  } catch (...) {
    b->error = "unknown C++ exception";
  }
  return 1;
}

const char* k_error(void* self) { return static_cast<Base*>(self)->error.c_str(); }
void k_destroy(void* self) { delete static_cast<Base*>(self); }

bool builtin(const Kernel& k) { return k.k.outputs == &k_outputs && k.k.self != nullptr; }

Kernel* wrap(std::unique_ptr<Base> b, const char* kind) {
  auto* k = new Kernel();
  k->kind = kind;
  k->k.abi = SOACOSIM_KERNEL_ABI;
  k->k.reset = &k_reset;
  k->k.outputs = &k_outputs;
  k->k.update = b->has_update() ? &k_update : nullptr;
  k->k.last_error = &k_error;
  k->k.destroy = &k_destroy;
  k->k.self = b.release();
  return k;
}

// --- arguments from Python (construction only)
Vec vec_of(nb::handle h, size_t count, const char* what) {
  soa_nb::Arg a;
  a.acquire(h, what);
  size_t total = 1;
  for (int i = 0; i < a.ndim(); ++i) total *= a.shape(i);
  if (count != size_t(-1) && total != count)
    throw nb::value_error((std::string(what) + ": expected " + std::to_string(count) +
                           " values, got " + std::to_string(total))
                              .c_str());
  return Vec(a.data(), a.data() + total);
}

VecX eig_of(nb::handle h, size_t count, const char* what) {
  const Vec v = vec_of(h, count, what);
  return Eigen::Map<const VecX>(v.data(), static_cast<Eigen::Index>(v.size()));
}

// numpy's float64 dot product of a row of a C-ordered matrix with a vector (numpy calls
// BLAS gemv, OpenBLAS's dgemv_t kernel): four-lane FMA accumulators over the first
// m - m % 4 terms (lane l takes terms l, l + 4, ...), summed (l0 + l2) + (l1 + l3), then the
// remaining one to three terms as the kernel's scalar tail. Checked bit for bit against
// numpy for the widths the blocks use (tests/test_native_kernels.py).
double dot_row(const double* a, const double* x, int m) {
  const int m4 = m - (m & 3);
  double lane[4] = {0.0, 0.0, 0.0, 0.0};
  for (int i = 0; i < m4; ++i) lane[i & 3] = std::fma(a[i], x[i], lane[i & 3]);
  double y = m4 ? (lane[0] + lane[2]) + (lane[1] + lane[3]) : 0.0;
  switch (m & 3) {
    case 1:
      y = std::fma(a[m4], x[m4], y);
      break;
    case 2:
      y = y + std::fma(a[m4], x[m4], a[m4 + 1] * x[m4 + 1]);
      break;
    case 3:
      y = y + std::fma(a[m4 + 2], x[m4 + 2], std::fma(a[m4], x[m4], a[m4 + 1] * x[m4 + 1]));
      break;
    default:
      break;
  }
  return y;
}

// numpy's y = v . M for a C-ordered M (m, k) (or M^T v for a transposed view): BLAS gemv
// in OpenBLAS's dgemv_n kernel. Output j sums a_i x_i, a_i = M[i, j], i < k. The first
// m - m % 4 outputs go through the vector kernel: blocks of four terms as
// fma(a3, x3, fma(a2, x2, fma(a0, x0, a1 x1))), a pair as fma(a0, x0, a1 x1), a single term
// added; the last m % 4 outputs are sequential fused multiply-adds. Checked bit for bit
// against numpy (tests/test_native_kernels.py).
double dot_col(const double* a, ptrdiff_t stride, const double* x, int k, bool vector_row) {
  double y = 0.0;
  if (!vector_row) {
    for (int i = 0; i < k; ++i) y = std::fma(a[i * stride], x[i], y);
    return y;
  }
  int i = 0;
  for (; i + 4 <= k; i += 4)
    y = y + std::fma(a[(i + 3) * stride], x[i + 3],
                     std::fma(a[(i + 2) * stride], x[i + 2],
                              std::fma(a[i * stride], x[i], a[(i + 1) * stride] * x[i + 1])));
  if (k - i >= 2) {
    y = y + std::fma(a[i * stride], x[i], a[(i + 1) * stride] * x[i + 1]);
    i += 2;
  }
  if (k - i == 1) y = y + a[i * stride] * x[i];
  return y;
}

// The product of a diagonal-block gain matrix with psi as numpy evaluates it: row i of
// [diag(a) diag(b)] psi has two nonzero terms, a_i psi_i + b_i psi_{n+i}, each product
// rounded once and then added (the BLAS lanes above hold them apart); a non-finite psi_j
// meets a zero of every other row and makes it NaN (0 * inf), as in numpy.
inline double two_term(double a, double x, double b, double y, int nonfinite_others) {
  if (nonfinite_others > 0) return kNaN;
  return a * x + b * y;
}

// ------------------------------------------------------------------ trajectories
// controllers.JointSines: outputs q_d, qd_d, qdd_d.
class JointSinesK final : public Base {
 public:
  JointSinesK(Vec w3, Vec phi3, Vec coef3, Vec off, Vec A, Vec Aw, Vec Aw2, Vec w, Vec phi,
              double ramp)
      : n_(static_cast<int>(off.size())), w3_(std::move(w3)), phi3_(std::move(phi3)),
        coef3_(std::move(coef3)), off_(std::move(off)), A_(std::move(A)), Aw_(std::move(Aw)),
        Aw2_(std::move(Aw2)), w_(std::move(w)), phi_(std::move(phi)), ramp_(ramp),
        buf_(3 * n_), s_(n_), c_(n_) {
    out_widths = {n_, n_, n_};
  }

  bool outputs(double t, const double* const*, double* const* out, uint64_t ports) override {
    double* q = buf_.data();
    double* qd = q + n_;
    double* qdd = qd + n_;
    if (ramp_ != 0.0 && t < ramp_) {
      eval_ramp(t, q, qd, qdd);
    } else {
      // one sin over [w t + phi, w t + phi + pi/2, w t + phi] times [A, A w, -A w^2]
      for (int i = 0; i < 3 * n_; ++i) {
        double a = w3_[i] * t;
        a += phi3_[i];
        buf_[i] = coef3_[i] * std::sin(a);
      }
      for (int i = 0; i < n_; ++i) q[i] += off_[i];
    }
    for (int j = 0; j < 3; ++j)
      if (ports >> j & 1) std::memcpy(out[j], buf_.data() + j * n_, n_ * sizeof(double));
    return true;
  }

 private:
  // JointSines._eval with the quintic smoothstep ramp, operation for operation.
  void eval_ramp(double t, double* q, double* qd, double* qdd) {
    for (int i = 0; i < n_; ++i) {
      double a = w_[i] * t;
      a += phi_[i];
      s_[i] = std::sin(a);
      c_[i] = std::cos(a);
    }
    const double r = ramp_;
    const double x = std::max(t, 0.0) / r;
    const double g = x * x * x * (10.0 + x * (-15.0 + 6.0 * x));
    const double g1 = 30.0 * x * x * std::pow(1.0 - x, 2.0) / r;
    const double g2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (r * r);
    const double mg = -g, g1x2 = 2.0 * g1;
    for (int i = 0; i < n_; ++i) {
      q[i] = A_[i] * s_[i];
      qd[i] = Aw_[i] * c_[i];
      qdd[i] = Aw2_[i] * s_[i];
      qdd[i] *= mg;
      qdd[i] += g2 * q[i];
      qdd[i] += g1x2 * qd[i];
      qd[i] *= g;
      qd[i] += g1 * q[i];
      q[i] *= g;
      q[i] += off_[i];
    }
  }

  int n_;
  Vec w3_, phi3_, coef3_, off_, A_, Aw_, Aw2_, w_, phi_;
  double ramp_;
  Vec buf_, s_, c_;
};

// controllers.QuinticWaypoints.
class QuinticK final : public Base {
 public:
  QuinticK(Vec times, Vec T, Vec P, Vec DP, int n)
      : n_(n), t_(std::move(times)), T_(std::move(T)), P_(std::move(P)), DP_(std::move(DP)) {
    out_widths = {n_, n_, n_};
  }

  bool outputs(double t, const double* const*, double* const* out, uint64_t ports) override {
    const int N = static_cast<int>(t_.size());
    if (t <= t_[0] || t >= t_[N - 1]) {
      const double* p = t <= t_[0] ? P_.data() : P_.data() + (N - 1) * n_;
      if (ports & 1) std::memcpy(out[0], p, n_ * sizeof(double));
      if (ports & 2) std::fill(out[1], out[1] + n_, 0.0);
      if (ports & 4) std::fill(out[2], out[2] + n_, 0.0);
      return true;
    }
    // bisect.bisect_right(ts, t) - 1
    const int k = static_cast<int>(std::upper_bound(t_.begin(), t_.end(), t) - t_.begin()) - 1;
    const double T = T_[k];
    const double r = (t - t_[k]) / T;
    const double s = r * r * r * (10.0 + r * (-15.0 + 6.0 * r));
    const double s1 = 30.0 * r * r * std::pow(1.0 - r, 2.0) / T;
    const double s2 = 60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (T * T);
    const double* dp = DP_.data() + k * n_;
    const double* p = P_.data() + k * n_;
    for (int i = 0; i < n_; ++i) {
      if (ports & 1) out[0][i] = dp[i] * s + p[i];
      if (ports & 2) out[1][i] = dp[i] * s1;
      if (ports & 4) out[2][i] = dp[i] * s2;
    }
    return true;
  }

 private:
  int n_;
  Vec t_, T_, P_, DP_;
};

// controllers.EllipseTrajectory: the quintic Hermite of the interval by Horner's rule on
// [q; qd; qdd] side by side, EllipseTrajectory._horner operation for operation (elementwise
// products and sums, no fused multiply-add in this module): the same bits on every CPU.
class EllipseK final : public Base {
 public:
  EllipseK(Vec D, int N, int n, double period, double h)
      : n_(n), N_(N), D_(std::move(D)), period_(period), h_(h) {
    out_widths = {n_, n_, n_};
  }

  bool outputs(double t, const double* const*, double* const* out, uint64_t ports) override {
    // Python's float t % period: fmod with the divisor's sign
    double m = std::fmod(t, period_);
    if (m != 0.0) {
      if ((period_ < 0) != (m < 0)) m += period_;
    } else {
      m = std::copysign(0.0, period_);
    }
    const double x = m / h_;
    int k = static_cast<int>(x);
    if (k >= N_) k = N_ - 1;  // t % period rounding up to the period
    const double r = x - k;
    const size_t w = 3 * size_t(n_);  // a row of D[k]: the r^j coefficients of q, qd, qdd
    const double* D = D_.data() + size_t(k) * 6 * w;
    for (int p = 0; p < 3; ++p) {
      if (!(ports >> p & 1)) continue;
      for (int i = 0; i < n_; ++i) {
        const size_t c = size_t(p) * n_ + i;
        double y = D[5 * w + c] * r;
        for (int j = 4; j >= 1; --j) {
          y = y + D[j * w + c];
          y = y * r;
        }
        out[p][i] = y + D[c];
      }
    }
    return true;
  }

 private:
  int n_, N_;
  Vec D_;
  double period_, h_;
};

// controllers.FourierTrajectory (Swevers et al. 1997, the block's docstring): one sin over
// [l w t; l w t + pi/2] (the cosines as shifted sines), then [q - q0; qd; qdd] = C sc with
// numpy's row dot product (dot_row), then q += q0 -- FourierTrajectory._fill operation for
// operation. Only the rows of the requested ports are computed (each row is independent).
// Bit for bit for 2L < 8 terms; from 2L = 8 on, the last 3n % 4 rows (the 6-DOF robot's
// last two qdd_d rows), which OpenBLAS's dgemv_t takes in another kernel than the groups of
// four, can differ in the last bits (measured: <= 2.5e-13 relative, within the 1e-12 bound
// tests/test_native_kernels.py checks); that kernel's summation order is not reproduced yet.
class FourierK final : public Base {
 public:
  FourierK(Vec C, Vec freq2, Vec phase2, Vec q0)
      : n_(static_cast<int>(q0.size())), m_(static_cast<int>(freq2.size())),
        C_(std::move(C)), freq2_(std::move(freq2)), phase2_(std::move(phase2)),
        q0_(std::move(q0)), sc_(m_) {
    out_widths = {n_, n_, n_};
  }

  bool outputs(double t, const double* const*, double* const* out, uint64_t ports) override {
    if (!(ports & 7)) return true;
    for (int i = 0; i < m_; ++i) {
      double a = freq2_[i] * t;  // np.multiply(freq2, t), then += phase2: two roundings
      a += phase2_[i];
      sc_[i] = std::sin(a);
    }
    for (int j = 0; j < 3; ++j) {
      if (!(ports >> j & 1)) continue;
      const double* rows = C_.data() + size_t(j) * n_ * m_;
      for (int i = 0; i < n_; ++i) out[j][i] = dot_row(rows + size_t(i) * m_, sc_.data(), m_);
    }
    if (ports & 1)
      for (int i = 0; i < n_; ++i) out[0][i] += q0_[i];
    return true;
  }

 private:
  int n_, m_;
  Vec C_, freq2_, phase2_, q0_;
  Vec sc_;
};

// ------------------------------------------------------------------ computed torque
// controllers.PDOuterLoop: u = qdd_d + K_v (qd_d - qd) + K_p (q_d - q) (eq. 4.13).
class PDOuterK final : public Base {
 public:
  PDOuterK(Vec kp, Vec kv) : n_(static_cast<int>(kp.size())), kp_(std::move(kp)),
                             kv_(std::move(kv)), e_(n_), ed_(n_) {
    ports_like({"q_d", "qd_d", "qdd_d", "q", "qd"}, {n_, n_, n_, n_, n_}, {n_});
  }

  bool outputs(double, const double* const* in, double* const* out, uint64_t ports) override {
    if (!(ports & 1)) return true;
    int bad = 0;
    for (int i = 0; i < n_; ++i) {
      e_[i] = in[0][i] - in[3][i];   // eq. 4.3
      ed_[i] = in[1][i] - in[4][i];  // eq. 4.4
      bad += !std::isfinite(e_[i]) + !std::isfinite(ed_[i]);
    }
    double* u = out[0];
    for (int i = 0; i < n_; ++i) {
      const int own = !std::isfinite(e_[i]) + !std::isfinite(ed_[i]);
      u[i] = two_term(kp_[i], e_[i], kv_[i], ed_[i], bad - own);
      u[i] += in[2][i];
    }
    return true;
  }

 private:
  int n_;
  Vec kp_, kv_, e_, ed_;
};

// controllers.InverseDynamicsInnerLoop: tau = ID_model(q, qd, u) (eqs. 4.11, 4.13).
class InverseDynamicsK final : public Base {
 public:
  explicit InverseDynamicsK(soa::Model model)
      : model_(std::move(model)), data_(model_), n_(model_.n) {
    ports_like({"u", "q", "qd"}, {n_, n_, n_}, {n_});
  }

  bool outputs(double, const double* const* in, double* const* out, uint64_t ports) override {
    if (!(ports & 1)) return true;
    // the core's argument check (q, qd, qdd) raises; the block then names the input
    if (!all_finite(in[0], n_) || !all_finite(in[1], n_) || !all_finite(in[2], n_))
      return fail_inputs(in);
    using M = Eigen::Map<const VecX>;
    soa::inverse_dynamics(model_, data_, M(in[1], n_), M(in[2], n_), M(in[0], n_), nullptr,
                          Eigen::Map<VecX>(out[0], n_));
    return true;
  }

 private:
  soa::Model model_;
  soa::Data data_;
  int n_;
};

// controllers.TorqueLimit: tau = clip(tau_in, -limit, limit), saturated = tau != tau_in.
class TorqueLimitK final : public Base {
 public:
  explicit TorqueLimitK(Vec lim) : n_(static_cast<int>(lim.size())), lim_(std::move(lim)),
                                   neg_(n_) {
    for (int i = 0; i < n_; ++i) neg_[i] = -lim_[i];
    ports_like({"tau_in"}, {n_}, {n_, n_});
  }

  bool outputs(double, const double* const* in, double* const* out, uint64_t ports) override {
    for (int i = 0; i < n_; ++i) {
      const double x = in[0][i];
      // np.minimum / np.maximum: NaN propagates
      double v = std::isnan(x) ? x : (x < lim_[i] ? x : lim_[i]);
      v = std::isnan(v) ? v : (v > neg_[i] ? v : neg_[i]);
      if (ports & 1) out[0][i] = v;
      if (ports & 2) out[1][i] = v != x ? 1.0 : 0.0;
    }
    return true;
  }

 private:
  int n_;
  Vec lim_, neg_;
};

// controllers.PDGravity: tau = K_p e + K_v e' + g_hat(q).
class PDGravityK final : public Base {
 public:
  PDGravityK(soa::Model model, Vec kp, Vec kv)
      : model_(std::move(model)), data_(model_), n_(model_.n), kp_(std::move(kp)),
        kv_(std::move(kv)), zero_(VecX::Zero(n_)), g_(n_), e_(n_), ed_(n_) {
    ports_like({"q_d", "qd_d", "q", "qd"}, {n_, n_, n_, n_}, {n_});
  }

  bool outputs(double, const double* const* in, double* const* out, uint64_t ports) override {
    if (!(ports & 1)) return true;
    if (!all_finite(in[2], n_)) return fail_inputs(in);  // the core checks q
    soa::inverse_dynamics(model_, data_, Eigen::Map<const VecX>(in[2], n_), zero_, zero_,
                          nullptr, g_);
    int bad = 0;
    for (int i = 0; i < n_; ++i) {
      e_[i] = in[0][i] - in[2][i];
      ed_[i] = in[1][i] - in[3][i];
      bad += !std::isfinite(e_[i]) + !std::isfinite(ed_[i]);
    }
    double* tau = out[0];
    for (int i = 0; i < n_; ++i) {
      const int own = !std::isfinite(e_[i]) + !std::isfinite(ed_[i]);
      tau[i] = two_term(kp_[i], e_[i], kv_[i], ed_[i], bad - own);
      tau[i] += g_[i];
    }
    return true;
  }

 private:
  soa::Model model_;
  soa::Data data_;
  int n_;
  Vec kp_, kv_;
  VecX zero_, g_;
  Vec e_, ed_;
};

// ------------------------------------------------------------------ adaptive
// controllers.AdaptiveCTC with native=True: the same compiled law (actc_core.hpp) the block
// calls, with the block's caching of the instant (update after outputs at the same t).
class ActcK final : public Base {
 public:
  explicit ActcK(ActcCore core)
      : core_(std::move(core)), n_(core_.dof()), r_(core_.adapted()), tau_(n_), mhat_(r_) {
    ports_like({"q_d", "qd_d", "qdd_d", "q", "qd", "qdd"}, {n_, n_, n_, n_, n_, n_},
               {n_, r_});
  }

  void reset(double) override {
    core_.reset();
    t_cache_ = kNaN;
  }

  bool outputs(double t, const double* const* in, double* const* out, uint64_t ports) override {
    if (!(ports & 1)) {  // m_hat alone: the estimates, no input read
      if (ports & 2) std::memcpy(out[1], core_.theta().data(), r_ * sizeof(double));
      return true;
    }
    for (int p = 0; p < 5; ++p)
      if (!all_finite(in[p], n_)) return fail_inputs(in);
    core_.outputs(in[0], in[1], in[2], in[3], in[4], out[0],
                  (ports & 2) ? out[1] : mhat_.data());
    t_cache_ = t;
    return true;
  }

  bool has_update() const override { return true; }

  bool update(double t, const double* const* in) override {
    if (t != t_cache_) {  // B^T P psi of this instant comes from outputs()
      double* scratch[2] = {tau_.data(), mhat_.data()};
      if (!outputs(t, in, scratch, 3)) return false;
    }
    if (!all_finite(in[3], n_) || !all_finite(in[4], n_) || !all_finite(in[5], n_))
      return fail_inputs(in);
    core_.update(in[3], in[4], in[5]);
    return true;
  }

  std::vector<Vec> state() const override {
    const VecX& th = core_.theta();
    std::vector<Vec> s{Vec(th.data(), th.data() + th.size()), Vec{t_cache_}};
    if (core_.least_squares()) {
      const MatX& P = core_.gain();
      s.emplace_back(P.data(), P.data() + P.size());
    }
    return s;
  }

 private:
  ActcCore core_;
  int n_, r_;
  Vec tau_, mhat_;
  double t_cache_ = kNaN;
};

// controllers.SlotineLi (numpy in Python): the same operations, numpy's dot products as
// dot_row.
class SlotineLiK final : public Base {
 public:
  SlotineLiK(soa::Model model, Vec Lambda, Vec KD2, Vec G, Vec theta0, Vec gdt, Vec gmdt,
             Vec lo, Vec hi, double sdt, bool known, int r)
      : model_(std::move(model)), data_(model_), n_(model_.n),
        c_(n_ + (model_.payload_mass > 0.0 ? 1 : 0)), r_(r), L_(std::move(Lambda)),
        KD2_(std::move(KD2)), G_(std::move(G)), theta0_(std::move(theta0)),
        gdt_(std::move(gdt)), gmdt_(std::move(gmdt)), lo_(std::move(lo)), hi_(std::move(hi)),
        sdt_(sdt), known_(known), theta_(theta0_), psi_(2 * n_), Z_(3 * n_), W_(n_, c_),
        W2_(n_, c_), zero_(VecX::Zero(n_)), tau_(n_), mhat_(r_), g_(r_), rate_(r_) {
    ports_like({"q_d", "qd_d", "qdd_d", "q", "qd"}, {n_, n_, n_, n_, n_}, {n_, r_});
  }

  void reset(double) override {
    theta_ = theta0_;
    t_cache_ = kNaN;
  }

  bool outputs(double t, const double* const* in, double* const* out, uint64_t ports) override {
    if (!(ports & 1)) {
      if (ports & 2) std::memcpy(out[1], theta_.data(), r_ * sizeof(double));
      return true;
    }
    if (!regress(in)) return false;
    double* tau = out[0];
    for (int i = 0; i < n_; ++i) tau[i] = dot_row(W_.data() + i * c_, theta_.data(), c_);
    const double* v2 = Z_.data();
    const double* a1 = Z_.data() + 2 * n_;
    for (int i = 0; i < n_; ++i) tau[i] -= KD2_[i] * v2[i];  // K_D s
    if (known_) {
      const double* qd = in[4];
      for (int i = 0; i < n_; ++i) {
        const double v = qd[i];
        const double sg = std::isnan(v) ? v : double((v > 0.0) - (v < 0.0));
        tau[i] += sg * model_.coulomb[i];
        tau[i] += model_.viscous[i] * v;
        tau[i] += model_.armature[i] * (a1[i] * 2.0);
      }
    }
    t_cache_ = t;
    std::memcpy((ports & 2) ? out[1] : mhat_.data(), theta_.data(), r_ * sizeof(double));
    return true;
  }

  bool has_update() const override { return true; }

  bool update(double t, const double* const* in) override {
    if (t != t_cache_ && !regress(in)) return false;  // else Y and s of outputs() at t
    const double* v2 = Z_.data();
    // g = W^T[:r] v2: numpy's dot of the transposed view (BLAS dgemv_n, see dot_col)
    const int vec_rows = r_ - (r_ & 3);
    for (int k = 0; k < r_; ++k) g_[k] = dot_col(W_.data() + k, c_, v2, n_, k < vec_rows);
    step_estimates();
    return true;
  }

  std::vector<Vec> state() const override {
    return {theta_, Vec(Z_.begin(), Z_.begin() + n_), Vec{t_cache_}};
  }

 private:
  // SlotineLi._regress: Y into W_, [v2; v1; a1] into Z_ (false: the block would raise)
  bool regress(const double* const* in) {
    const double *q_d = in[0], *qd_d = in[1], *qdd_d = in[2], *q = in[3], *qd = in[4];
    int bad = 0;
    for (int i = 0; i < n_; ++i) {
      psi_[i] = q[i] - q_d[i];
      psi_[n_ + i] = qd[i] - qd_d[i];
    }
    for (int j = 0; j < 2 * n_; ++j) bad += !std::isfinite(psi_[j]);
    // Z = G psi, G = [[L/2, I/2], [-k1 L, k1 I], [0, -L/2]] (3n x 2n, C order)
    const int m = 2 * n_;
    for (int i = 0; i < 2 * n_; ++i) {
      const int j = i % n_;
      const double* row = G_.data() + size_t(i) * m;
      const int own = !std::isfinite(psi_[j]) + !std::isfinite(psi_[n_ + j]);
      Z_[i] = two_term(row[j], psi_[j], row[n_ + j], psi_[n_ + j], bad - own);
    }
    for (int j = 0; j < n_; ++j) {
      const double* row = G_.data() + size_t(2 * n_ + j) * m;
      const int own = !std::isfinite(psi_[n_ + j]);
      Z_[2 * n_ + j] = bad - own > 0 ? kNaN : row[n_ + j] * psi_[n_ + j];
    }
    double* v2 = Z_.data();
    double* v1 = v2 + n_;
    double* a1 = v1 + n_;
    for (int i = 0; i < n_; ++i) {
      v1[i] += qd_d[i] * k1x2_;
      a1[i] += qdd_d[i] * 0.5;
    }
    // the core's argument checks: mass_regressor(q, v1, a1) then (q, v2, 0)
    if (!all_finite(q, n_) || !all_finite(v1, n_) || !all_finite(a1, n_) ||
        !all_finite(v2, n_)) {
      for (int p = 0; p < 5; ++p)
        if (!all_finite(in[p], n_)) return fail_inputs(in);
      const char* arg = "qd";
      const double* x = v1;
      if (all_finite(v1, n_)) {
        arg = all_finite(a1, n_) ? "qd" : "qdd";
        x = all_finite(a1, n_) ? v2 : a1;
      }
      int i = 0;
      while (std::isfinite(x[i])) ++i;
      error = "block '" + name + "': evaluation failed: " + arg + "[" + std::to_string(i) +
              "] is not finite (" + std::to_string(x[i]) + ")";
      return false;
    }
    using M = Eigen::Map<const VecX>;
    soa::mass_regressor(model_, data_, M(q, n_), M(v1, n_), M(a1, n_), W_);
    soa::mass_regressor(model_, data_, M(q, n_), M(v2, n_), zero_, W2_);
    for (int i = 0; i < n_; ++i)
      for (int k = 0; k < c_; ++k) {
        double w = W_(i, k) * 2.0;
        w -= W2_(i, k);
        W_(i, k) = w;  // Y = M qdd_r + C(q, qd) qd_r + g
      }
    return true;
  }

  // _MassEstimator._step_estimates: theta += dt (Gamma g - sigma (theta - theta0)), clip
  void step_estimates() {
    if (!gdt_.empty()) {
      for (int k = 0; k < r_; ++k) rate_[k] = gdt_[k] * g_[k];
    } else {
      for (int k = 0; k < r_; ++k) rate_[k] = dot_row(gmdt_.data() + k * r_, g_.data(), r_);
    }
    if (sdt_ > 0.0)
      for (int k = 0; k < r_; ++k) {
        double d = theta_[k] - theta0_[k];
        d *= sdt_;
        rate_[k] -= d;
      }
    for (int k = 0; k < r_; ++k) {
      double th = theta_[k] + rate_[k];
      th = std::isnan(th) ? th : (th > lo_[k] ? th : lo_[k]);  // np.maximum
      th = std::isnan(th) ? th : (th < hi_[k] ? th : hi_[k]);  // np.minimum
      theta_[k] = th;
    }
  }

  soa::Model model_;
  soa::Data data_;
  int n_, c_, r_;
  Vec L_, KD2_, G_, theta0_, gdt_, gmdt_, lo_, hi_;
  double sdt_;
  bool known_;
  Vec theta_, psi_, Z_;
  MatX W_, W2_;
  VecX zero_;
  Vec tau_, mhat_, g_, rate_;
  double t_cache_ = kNaN;
  const double k1x2_ = 2.0 * (1.0 / (2.0 * std::sqrt(2.0)));
};

// ------------------------------------------------------------------ cosim's small blocks
// cosim.UnitDelay: y = the input of the previous sample.
class UnitDelayK final : public Base {
 public:
  explicit UnitDelayK(Vec initial) : n_(static_cast<int>(initial.size())),
                                     initial_(std::move(initial)), state_(initial_) {
    ports_like({"u"}, {n_}, {n_});
  }
  void reset(double) override { state_ = initial_; }
  bool outputs(double, const double* const*, double* const* out, uint64_t ports) override {
    if (ports & 1) std::memcpy(out[0], state_.data(), n_ * sizeof(double));
    return true;
  }
  bool has_update() const override { return true; }
  bool update(double, const double* const* in) override {
    std::memcpy(state_.data(), in[0], n_ * sizeof(double));
    return true;
  }
  std::vector<Vec> state() const override { return {state_}; }

 private:
  int n_;
  Vec initial_, state_;
};

// cosim.Constant.
class ConstantK final : public Base {
 public:
  explicit ConstantK(Vec value) : value_(std::move(value)) {
    out_widths = {static_cast<int>(value_.size())};
  }
  bool outputs(double, const double* const*, double* const* out, uint64_t ports) override {
    if (ports & 1) std::memcpy(out[0], value_.data(), value_.size() * sizeof(double));
    return true;
  }

 private:
  Vec value_;
};

// ------------------------------------------------------------------ Python face
Kernel* named(std::unique_ptr<Base> b, const std::string& name, const char* kind) {
  b->name = name;
  Kernel* k = wrap(std::move(b), kind);
  k->block = name;
  return k;
}

soa::Model model_of(nb::dict description) { return soa_nb::model_from_description(description); }

// Pointers to the float64 C-contiguous numpy arrays of `arrays`; outputs must be writable
// exact ndarrays (the kernel writes into them in place).
void pointers(const Kernel& self, nb::handle arrays, bool writable, std::vector<double*>& out,
              std::vector<std::unique_ptr<soa_nb::Arg>>& keep, const char* what) {
  nb::sequence seq = nb::borrow<nb::sequence>(arrays);
  const size_t count = nb::len(seq);
  const Base* b = builtin(self) ? static_cast<const Base*>(self.k.self) : nullptr;
  const std::vector<int>* widths = b ? (writable ? &b->out_widths : &b->in_widths) : nullptr;
  if (widths && count != widths->size())
    throw nb::value_error((std::string(what) + ": kernel '" + self.kind + "' has " +
                           std::to_string(widths->size()) + " ports, got " +
                           std::to_string(count) + " arrays")
                              .c_str());
  out.resize(count);
  for (size_t j = 0; j < count; ++j) {
    nb::handle h = seq[j];
    size_t size = 0;
    if (writable) {
      const soa_nb::NumpyHead* a = soa_nb::fast_array(h.ptr(), true);
      if (!a || a->nd != 1)
        throw nb::value_error((std::string(what) + "[" + std::to_string(j) + "] " +
                               not_writable(h, "the kernel writes its values there",
                                            "a writable C-contiguous 1-D float64 numpy array"))
                                  .c_str());
      out[j] = reinterpret_cast<double*>(a->data);
      size = static_cast<size_t>(a->dimensions[0]);
    } else {
      keep.emplace_back(new soa_nb::Arg());
      keep.back()->acquire(h, what);
      if (keep.back()->ndim() != 1)
        throw nb::value_error((std::string(what) + "[" + std::to_string(j) +
                               "] must be a 1-D float64 array")
                                  .c_str());
      out[j] = const_cast<double*>(keep.back()->data());
      size = keep.back()->shape(0);
    }
    if (widths && size != static_cast<size_t>((*widths)[j]))
      throw nb::value_error((std::string(what) + "[" + std::to_string(j) + "] has " +
                             std::to_string(size) + " values, port width is " +
                             std::to_string((*widths)[j]))
                                .c_str());
  }
}

void check_self(const Kernel& self) {
  if (!self.k.outputs || !self.k.reset || !self.k.last_error)
    throw nb::value_error(("kernel '" + self.kind + "' is not usable (no C interface)").c_str());
}

[[noreturn]] void raise_failure(const Kernel& self, const char* call) {
  throw std::runtime_error(failure_message(self, call));
}

nb::list state_of(const Kernel& self) {
  if (!builtin(self))
    throw nb::type_error(("kernel '" + self.kind + "' is not a built-in kernel").c_str());
  nb::list out;
  for (const Vec& v : static_cast<const Base*>(self.k.self)->state()) {
    soa_nb::Out o(nb::none(), nb::int_(v.size()), {v.size()});
    if (!v.empty()) std::memcpy(o.ptr, v.data(), v.size() * sizeof(double));
    out.append(o.result());
  }
  return out;
}

// A user's kernel from a shared library (cosim.NativeBlock, docs/native-kernels.md):
// dlopen, the create function, its soacosim_kernel checked; the library stays loaded as long
// as the Kernel (its destroy runs first, in ~Kernel, then `keep` closes the library).
Kernel* load_user_kernel(const std::string& path, const std::string& symbol,
                         const std::vector<double>& params, const std::string& block) {
  dlerror();
  void* lib = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (!lib) {
    const char* why = dlerror();
    throw nb::value_error(("cannot load kernel library '" + path + "': " +
                           (why ? why : "unknown error"))
                              .c_str());
  }
  nb::capsule closer(lib, [](void* h) noexcept { dlclose(h); });
  dlerror();
  void* sym = dlsym(lib, symbol.c_str());
  if (!sym) {
    const char* why = dlerror();
    throw nb::value_error(("kernel library '" + path + "' has no symbol '" + symbol + "'" +
                           (why ? std::string(": ") + why : std::string()))
                              .c_str());
  }
  auto create = reinterpret_cast<soacosim_kernel_create_fn>(sym);
  soacosim_kernel k{};
  char err[1024] = {0};
  const int rc = create(params.data(), params.size(), &k, err, sizeof err);
  err[sizeof err - 1] = '\0';
  if (rc != 0) {
    if (k.destroy && k.self) k.destroy(k.self);
    throw nb::value_error(("kernel '" + path + "' (" + symbol + ") refused its parameters: " +
                           (err[0] ? err : "no message"))
                              .c_str());
  }
  const char* missing = k.abi != SOACOSIM_KERNEL_ABI ? "abi" : !k.reset ? "reset"
                        : !k.outputs ? "outputs" : !k.last_error ? "last_error"
                        : !k.destroy ? "destroy" : nullptr;
  if (missing) {
    if (k.destroy && k.self) k.destroy(k.self);
    throw nb::value_error(("kernel '" + path + "' (" + symbol + "): " +
                           (k.abi != SOACOSIM_KERNEL_ABI
                                ? "abi is " + std::to_string(k.abi) + ", expected " +
                                      std::to_string(SOACOSIM_KERNEL_ABI)
                                : std::string("its ") + missing + " function is NULL"))
                              .c_str());
  }
  auto* owner = new Kernel();
  owner->k = k;
  const size_t slash = path.find_last_of('/');
  owner->kind = "user:" + (slash == std::string::npos ? path : path.substr(slash + 1));
  owner->keep = std::move(closer);
  owner->block = block;
  return owner;
}

}  // namespace

void register_kernels(nb::module_& m) {
  nb::class_<Kernel>(m, "Kernel",
                     "One native block kernel (controllers/cpp/soacosim_kernel.h). Built by "
                     "the factories of this module or cosim.native_kernels.kernel_for; the "
                     "native engine calls it without Python, these methods call it from "
                     "Python (tests, cosim.NativeBlock under the Python master).")
      .def_ro("kind", &Kernel::kind)
      .def("reset",
           [](Kernel& self, double t0) {
             check_self(self);
             if (self.k.reset(self.k.self, t0) != 0) raise_failure(self, "reset");
           },
           "t0"_a, "Back to the initial state (RuntimeError with the kernel's message).")
      .def("outputs",
           [](Kernel& self, double t, nb::handle inputs, nb::handle outputs,
              uint64_t ports) {
             check_self(self);
             std::vector<double*> in, out;
             std::vector<std::unique_ptr<soa_nb::Arg>> keep;
             pointers(self, inputs, false, in, keep, "inputs");
             pointers(self, outputs, true, out, keep, "outputs");
             if (self.k.outputs(self.k.self, t, in.data(), out.data(), ports) != 0)
               raise_failure(self, "outputs");
           },
           "t"_a, "inputs"_a, "outputs"_a, "ports"_a = ~uint64_t(0),
           "Compute the output ports whose bit is set in `ports` into the `outputs` arrays "
           "(written in place) from the `inputs` arrays, both in the block's port order.")
      .def("update",
           [](Kernel& self, double t, nb::handle inputs) {
             check_self(self);
             if (!self.k.update) return;
             std::vector<double*> in;
             std::vector<std::unique_ptr<soa_nb::Arg>> keep;
             pointers(self, inputs, false, in, keep, "inputs");
             if (self.k.update(self.k.self, t, in.data()) != 0)
               raise_failure(self, "update");
           },
           "t"_a, "inputs"_a, "Advance the discrete state from t (no-op without state).")
      .def_prop_ro("has_update", [](const Kernel& self) { return self.k.update != nullptr; })
      .def_prop_ro("input_widths",
                   [](const Kernel& self) -> nb::object {
                     if (!builtin(self)) return nb::none();
                     return nb::cast(static_cast<const Base*>(self.k.self)->in_widths);
                   })
      .def_prop_ro("output_widths",
                   [](const Kernel& self) -> nb::object {
                     if (!builtin(self)) return nb::none();
                     return nb::cast(static_cast<const Base*>(self.k.self)->out_widths);
                   })
      .def("state", &state_of,
           "The observable state of a built-in kernel as a list of float arrays (used by "
           "cosim.native_kernels.sync_back).");

  const auto own = nb::rv_policy::take_ownership;
  m.def("joint_sines",
        [](nb::handle w3, nb::handle phi3, nb::handle coef3, nb::handle off, nb::handle A,
           nb::handle Aw, nb::handle Aw2, nb::handle w, nb::handle phi, double ramp,
           const std::string& name) {
          const size_t n = vec_of(off, size_t(-1), "offset").size();
          return named(std::make_unique<JointSinesK>(
                           vec_of(w3, 3 * n, "w3"), vec_of(phi3, 3 * n, "phi3"),
                           vec_of(coef3, 3 * n, "coef3"), vec_of(off, n, "offset"),
                           vec_of(A, n, "A"), vec_of(Aw, n, "Aw"), vec_of(Aw2, n, "Aw2"),
                           vec_of(w, n, "w"), vec_of(phi, n, "phi"), ramp),
                       name, "joint_sines");
        },
        "w3"_a, "phi3"_a, "coef3"_a, "offset"_a, "A"_a, "Aw"_a, "Aw2"_a, "w"_a, "phi"_a,
        "ramp"_a, "name"_a, own, "Kernel of controllers.JointSines (its precomputed arrays).");
  m.def("quintic_waypoints",
        [](nb::handle times, nb::handle T, nb::handle P, nb::handle DP, int dof,
           const std::string& name) {
          Vec ts = vec_of(times, size_t(-1), "times");
          const size_t N = ts.size();
          if (N < 2 || dof < 1) throw nb::value_error("quintic_waypoints: need >= 2 times");
          return named(std::make_unique<QuinticK>(std::move(ts), vec_of(T, N - 1, "T"),
                                                  vec_of(P, N * dof, "waypoints"),
                                                  vec_of(DP, (N - 1) * dof, "dp"), dof),
                       name, "quintic_waypoints");
        },
        "times"_a, "T"_a, "waypoints"_a, "dp"_a, "dof"_a, "name"_a, own,
        "Kernel of controllers.QuinticWaypoints.");
  m.def("ellipse",
        [](nb::handle D, int N, int dof, double period, double h, const std::string& name) {
          const size_t n = dof, nn = N;
          return named(std::make_unique<EllipseK>(vec_of(D, nn * 6 * 3 * n, "D"), N, dof,
                                                  period, h),
                       name, "ellipse");
        },
        "D"_a, "N"_a, "dof"_a, "period"_a, "h"_a, "name"_a, own,
        "Kernel of controllers.EllipseTrajectory (its Horner coefficients D).");
  m.def("fourier",
        [](nb::handle C, nb::handle freq2, nb::handle phase2, nb::handle q0,
           const std::string& name) {
          Vec f = vec_of(freq2, size_t(-1), "freq2");
          Vec z = vec_of(q0, size_t(-1), "q0");
          const size_t m = f.size(), n = z.size();
          if (m < 2 || n < 1) throw nb::value_error("fourier: need >= 1 harmonic and joint");
          return named(std::make_unique<FourierK>(vec_of(C, 3 * n * m, "C"), std::move(f),
                                                  vec_of(phase2, m, "phase2"), std::move(z)),
                       name, "fourier");
        },
        "C"_a, "freq2"_a, "phase2"_a, "q0"_a, "name"_a = "traj", own,
        "Kernel of controllers.FourierTrajectory (its (3n, 2L) matrix C, frequencies and "
        "phases of the 2L sines, q0).");
  m.def("pd_outer",
        [](nb::handle kp, nb::handle kv, const std::string& name) {
          Vec p = vec_of(kp, size_t(-1), "kp");
          const size_t n = p.size();
          return named(std::make_unique<PDOuterK>(std::move(p), vec_of(kv, n, "kv")), name,
                       "pd_outer");
        },
        "kp"_a, "kv"_a, "name"_a = "outer", own, "Kernel of controllers.PDOuterLoop.");
  m.def("inverse_dynamics",
        [](nb::dict description, const std::string& name) {
          return named(std::make_unique<InverseDynamicsK>(model_of(description)), name,
                       "inverse_dynamics");
        },
        "model_description"_a, "name"_a = "inner", own,
        "Kernel of controllers.InverseDynamicsInnerLoop (Robot.description()).");
  m.def("torque_limit",
        [](nb::handle limits, const std::string& name) {
          return named(std::make_unique<TorqueLimitK>(vec_of(limits, size_t(-1), "limits")),
                       name, "torque_limit");
        },
        "limits"_a, "name"_a = "limit", own, "Kernel of controllers.TorqueLimit.");
  m.def("pd_gravity",
        [](nb::dict description, nb::handle kp, nb::handle kv, const std::string& name) {
          soa::Model model = model_of(description);
          const size_t n = model.n;
          return named(std::make_unique<PDGravityK>(std::move(model), vec_of(kp, n, "kp"),
                                                    vec_of(kv, n, "kv")),
                       name, "pd_gravity");
        },
        "model_description"_a, "kp"_a, "kv"_a, "name"_a = "pd", own,
        "Kernel of controllers.PDGravity.");
  m.def("adaptive_ctc",
        [](nb::dict description, nb::handle kp, nb::handle kv, nb::handle P21,
           nb::handle P22, nb::handle gain, nb::handle lo, nb::handle hi, double sigma_dt,
           nb::handle theta0, int adapted, nb::handle sqrt_r, nb::handle p0,
           double forgetting_dt, bool tracking, const std::string& name) {
          soa::Model model = model_of(description);
          const int n = model.n;
          const int c = n + (model.payload_mass > 0.0 ? 1 : 0);
          const int r = adapted;
          if (r < 1 || r > c) throw nb::value_error("adaptive_ctc: adapted count out of range");
          const size_t nn = size_t(n) * n;
          MatX p21 = Eigen::Map<const MatX>(vec_of(P21, nn, "P21").data(), n, n);
          MatX p22 = Eigen::Map<const MatX>(vec_of(P22, nn, "P22").data(), n, n);
          const Vec gv = vec_of(gain, size_t(-1), "gain");
          VecX gdiag;
          MatX gmat;
          if (gv.size() == size_t(r))
            gdiag = Eigen::Map<const VecX>(gv.data(), r);
          else if (gv.size() == size_t(r) * r)
            gmat = Eigen::Map<const MatX>(gv.data(), r, r);
          else
            throw nb::value_error("adaptive_ctc: gain must have r or r*r values");
          ActcCore core(std::move(model), eig_of(kp, n, "kp"), eig_of(kv, n, "kv"),
                        std::move(p21), std::move(p22), std::move(gdiag), std::move(gmat),
                        eig_of(lo, r, "m_min"), eig_of(hi, r, "m_max"), sigma_dt,
                        eig_of(theta0, c, "theta0"), r);
          if (!sqrt_r.is_none())
            core.configure_ls(eig_of(sqrt_r, n, "sqrt_r"), eig_of(p0, r, "p0"),
                              forgetting_dt, tracking);
          return named(std::make_unique<ActcK>(std::move(core)), name, "adaptive_ctc");
        },
        "model_description"_a, "kp"_a, "kv"_a, "P21"_a, "P22"_a, "gain"_a, "m_min"_a,
        "m_max"_a, "sigma_dt"_a, "theta0"_a, "adapted"_a, "sqrt_r"_a.none() = nb::none(),
        "p0"_a.none() = nb::none(), "forgetting_dt"_a = 0.0, "tracking"_a = true,
        "name"_a = "actc", own,
        "Kernel of controllers.AdaptiveCTC (native=True): the arguments of its ActcKernel.");
  m.def("slotine_li",
        [](nb::dict description, nb::handle Lambda, nb::handle KD2, nb::handle G,
           nb::handle theta0, nb::handle gdt, nb::handle gmdt, nb::handle lo, nb::handle hi,
           double sdt, bool known, int adapted, const std::string& name) {
          soa::Model model = model_of(description);
          const size_t n = model.n;
          const size_t c = n + (model.payload_mass > 0.0 ? 1 : 0);
          const size_t r = adapted;
          if (r < 1 || r > c) throw nb::value_error("slotine_li: adapted count out of range");
          Vec gd = gdt.is_none() ? Vec() : vec_of(gdt, r, "gdt");
          Vec gm = gmdt.is_none() ? Vec() : vec_of(gmdt, r * r, "gmdt");
          if (gd.empty() == gm.empty())
            throw nb::value_error("slotine_li: give exactly one of gdt and gmdt");
          return named(std::make_unique<SlotineLiK>(
                           std::move(model), vec_of(Lambda, n, "Lambda"),
                           vec_of(KD2, n, "KD2"), vec_of(G, 6 * n * n, "G"),
                           vec_of(theta0, c, "theta0"), std::move(gd), std::move(gm),
                           vec_of(lo, r, "m_min"), vec_of(hi, r, "m_max"), sdt, known,
                           adapted),
                       name, "slotine_li");
        },
        "model_description"_a, "Lambda"_a, "KD2"_a, "G"_a, "theta0"_a, "gdt"_a.none(),
        "gmdt"_a.none(), "m_min"_a, "m_max"_a, "sigma_dt"_a, "known"_a, "adapted"_a,
        "name"_a = "slotine", own, "Kernel of controllers.SlotineLi (its folded gains).");
  m.def("unit_delay",
        [](nb::handle initial, const std::string& name) {
          return named(std::make_unique<UnitDelayK>(vec_of(initial, size_t(-1), "initial")),
                       name, "unit_delay");
        },
        "initial"_a, "name"_a = "delay", own, "Kernel of cosim.UnitDelay.");
  m.def("load_kernel", &load_user_kernel, "path"_a, "symbol"_a = "soacosim_kernel_create",
        "params"_a = std::vector<double>(), "block"_a = "", own,
        "A user's kernel from a shared library through the C ABI (soacosim_kernel.h).");
  m.def("constant",
        [](nb::handle value, const std::string& name) {
          return named(std::make_unique<ConstantK>(vec_of(value, size_t(-1), "value")), name,
                       "constant");
        },
        "value"_a, "name"_a = "const", own, "Kernel of cosim.Constant.");
}

}  // namespace soacosim
