// The adaptive computed-torque law (thesis eqs. 5.19 and 5.24) as one compiled step, so
// the Python block spends its time in the SOA core rather than in small numpy calls.
// controllers/adaptive.py keeps the same law in numpy as the reference; the tests check
// that both give the same torques and estimates.
#include <nanobind/nanobind.h>

#include <string>
#include <utility>

#include "nb_support.hpp"
#include "actc_core.hpp"
#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace soa_nb;

namespace {

// The nanobind face of soacosim::ActcCore (controllers/cpp/actc_core.hpp): arguments
// checked here, the law there (shared with the native kernel in kernels.cpp).
class ActcKernel {
 public:
  // gain: (r,) diagonal of Gamma*dt, or (r, r) Gamma*dt; P21, P22: (n, n) blocks of P.
  ActcKernel(nb::dict description, nb::handle kp, nb::handle kv, nb::handle P21,
             nb::handle P22, nb::handle gain, nb::handle lo, nb::handle hi, double sigma_dt,
             nb::handle theta0, int adapted)
      : core_(make_core(description, kp, kv, P21, P22, gain, lo, hi, sigma_dt, theta0,
                        adapted)),
        n_(core_.dof()),
        c_(core_.columns()),
        r_(core_.adapted()) {}

  void reset() { core_.reset(); }

  // Switch on the least-squares prediction-error step (composite adaptation, see
  // controllers/adaptive.py): sqrt_r (n,) torque weights R^1/2, p0 (r,) the diagonal of
  // the initial gain, forgetting_dt = lambda_0 dt of the bounded-gain forgetting.
  void configure_ls(nb::handle sqrt_r, nb::handle p0, double forgetting_dt, bool tracking) {
    core_.configure_ls(read(sqrt_r, n_, "sqrt_r"), read(p0, r_, "p0"), forgetting_dt,
                       tracking);
  }

  void outputs(nb::handle q_d, nb::handle qd_d, nb::handle qdd_d, nb::handle q,
               nb::handle qd, nb::handle tau_out, nb::handle mhat_out) {
    Arg aqd_d, aqdd_d, aq_d, aq, aqd;
    vec(aq_d, q_d, n_, "q_d");
    vec(aqd_d, qd_d, n_, "qd_d");
    vec(aqdd_d, qdd_d, n_, "qdd_d");
    vec(aq, q, n_, "q");
    vec(aqd, qd, n_, "qd");
    Out tau(tau_out, nb::none(), {static_cast<size_t>(n_)});
    Out mhat(mhat_out, nb::none(), {static_cast<size_t>(r_)});
    core_.outputs(aq_d.data(), aqd_d.data(), aqdd_d.data(), aq.data(), aqd.data(), tau.ptr,
                  mhat.ptr);
  }

  void update(nb::handle q, nb::handle qd, nb::handle qdd) {
    Arg aq, aqd, aqdd;
    vec(aq, q, n_, "q");
    vec(aqd, qd, n_, "qd");
    vec(aqdd, qdd, n_, "qdd");
    core_.update(aq.data(), aqd.data(), aqdd.data());
  }

  nb::object gain() const {
    Out o(nb::none(), nb::make_tuple(r_, r_), {static_cast<size_t>(r_), static_cast<size_t>(r_)});
    Eigen::Map<soa::MatX>(o.ptr, r_, r_) = core_.gain();
    return o.result();
  }

  nb::object theta() const {
    Out o(nb::none(), nb::int_(c_), {static_cast<size_t>(c_)});
    MapOut(o.ptr, c_) = core_.theta();
    return o.result();
  }

  // The estimates (c,) and, for the composite law, the gain (r, r) another instance of the
  // law reached (cosim.core.native_kernels.sync_back, after a run of the native engine).
  void set_state(nb::handle theta, nb::handle gain) {
    const soa::VecX th = read(theta, c_, "theta");
    if (core_.least_squares() && !gain.is_none()) {
      const soa::VecX P = read(gain, r_ * r_, "gain");
      core_.set_state(th.data(), P.data());
    } else {
      core_.set_state(th.data(), nullptr);
    }
  }

 private:
  static soacosim::ActcCore make_core(nb::dict description, nb::handle kp, nb::handle kv,
                                      nb::handle P21, nb::handle P22, nb::handle gain,
                                      nb::handle lo, nb::handle hi, double sigma_dt,
                                      nb::handle theta0, int adapted) {
    soa::Model model = model_from_description(description);
    const int n = model.n;
    const int c = n + (model.payload_mass > 0.0 ? 1 : 0);
    const int r = adapted;
    if (r < 1 || r > c) throw nb::value_error("adapted count out of range");
    soa::MatX p21 = Eigen::Map<const soa::MatX>(read(P21, n * n, "P21").data(), n, n);
    soa::MatX p22 = Eigen::Map<const soa::MatX>(read(P22, n * n, "P22").data(), n, n);
    soa::VecX gdiag;
    soa::MatX gmat;
    Arg a;
    a.acquire(gain, "gain");
    if (a.ndim() == 1 && a.shape(0) == static_cast<size_t>(r)) {
      gdiag = Eigen::Map<const soa::VecX>(a.data(), r);
    } else if (a.ndim() == 2 && a.shape(0) == static_cast<size_t>(r) &&
               a.shape(1) == static_cast<size_t>(r)) {
      gmat = Eigen::Map<const soa::MatX>(a.data(), r, r);
    } else {
      throw nb::value_error("gain must have shape (r,) or (r, r)");
    }
    soa::VecX kp_v = read(kp, n, "kp"), kv_v = read(kv, n, "kv");
    soa::VecX lo_v = read(lo, r, "m_min"), hi_v = read(hi, r, "m_max", true);
    soa::VecX th0 = read(theta0, c, "theta0");
    return soacosim::ActcCore(std::move(model), std::move(kp_v), std::move(kv_v),
                              std::move(p21), std::move(p22), std::move(gdiag),
                              std::move(gmat), std::move(lo_v), std::move(hi_v), sigma_dt,
                              std::move(th0), r);
  }

  static soa::VecX read(nb::handle h, int count, const char* name, bool allow_inf = false) {
    Arg a;
    a.acquire(h, name);
    size_t total = 1;
    for (int i = 0; i < a.ndim(); ++i) total *= a.shape(i);
    if (total != static_cast<size_t>(count))
      throw nb::value_error((std::string(name) + " must have " + std::to_string(count) +
                             " values")
                                .c_str());
    if (!allow_inf) check_finite(a.data(), count, name);
    return Eigen::Map<const soa::VecX>(a.data(), count);
  }

  soacosim::ActcCore core_;
  int n_, c_, r_;
};

}  // namespace

NB_MODULE(_adaptive_native, m) {
  m.doc() = "Compiled step of controllers.AdaptiveCTC (use the block, not this module).";
  nb::class_<ActcKernel>(m, "ActcKernel")
      .def(nb::init<nb::dict, nb::handle, nb::handle, nb::handle, nb::handle, nb::handle,
                    nb::handle, nb::handle, double, nb::handle, int>(),
           "description"_a, "kp"_a, "kv"_a, "P21"_a, "P22"_a, "gain"_a, "m_min"_a,
           "m_max"_a, "sigma_dt"_a, "theta0"_a, "adapted"_a)
      .def("reset", &ActcKernel::reset)
      .def("outputs", &ActcKernel::outputs, "q_d"_a, "qd_d"_a, "qdd_d"_a, "q"_a, "qd"_a,
           "tau"_a, "m_hat"_a)
      .def("update", &ActcKernel::update, "q"_a, "qd"_a, "qdd"_a)
      .def("theta", &ActcKernel::theta)
      .def("gain", &ActcKernel::gain)
      .def("configure_ls", &ActcKernel::configure_ls, "sqrt_r"_a, "p0"_a, "forgetting_dt"_a,
           "tracking"_a)
      .def("set_state", &ActcKernel::set_state, "theta"_a, "gain"_a = nb::none());
}
