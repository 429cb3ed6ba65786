// The adaptive computed-torque law (thesis eqs. 5.19 and 5.24) as one compiled step, so
// the Python block spends its time in the SOA core rather than in small numpy calls.
// controllers/adaptive.py keeps the same law in numpy as the reference; the tests check
// that both give the same torques and estimates.
#include <nanobind/nanobind.h>

#include <Eigen/Cholesky>

#include <string>

#include "nb_support.hpp"
#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;
using namespace soa_nb;

namespace {

class ActcKernel {
 public:
  // gain: (r,) diagonal of Gamma*dt, or (r, r) Gamma*dt; P21, P22: (n, n) blocks of P.
  ActcKernel(nb::dict description, nb::handle kp, nb::handle kv, nb::handle P21,
             nb::handle P22, nb::handle gain, nb::handle lo, nb::handle hi, double sigma_dt,
             nb::handle theta0, int adapted)
      : model_(model_from_description(description)), data_(model_), n_(model_.n) {
    c_ = n_ + (model_.payload_mass > 0.0 ? 1 : 0);
    r_ = adapted;
    if (r_ < 1 || r_ > c_) throw nb::value_error("adapted count out of range");
    kp_ = read(kp, n_, "kp");
    kv_ = read(kv, n_, "kv");
    P21_ = soa::MatX(n_, n_);
    P22_ = soa::MatX(n_, n_);
    P21_ = Eigen::Map<const soa::MatX>(read(P21, n_ * n_, "P21").data(), n_, n_);
    P22_ = Eigen::Map<const soa::MatX>(read(P22, n_ * n_, "P22").data(), n_, n_);
    Arg a;
    a.acquire(gain, "gain");
    if (a.ndim() == 1 && a.shape(0) == static_cast<size_t>(r_)) {
      gdiag_ = Eigen::Map<const soa::VecX>(a.data(), r_);
    } else if (a.ndim() == 2 && a.shape(0) == static_cast<size_t>(r_) &&
               a.shape(1) == static_cast<size_t>(r_)) {
      gmat_ = Eigen::Map<const soa::MatX>(a.data(), r_, r_);
    } else {
      throw nb::value_error("gain must have shape (r,) or (r, r)");
    }
    lo_ = read(lo, r_, "m_min");
    hi_ = read(hi, r_, "m_max", true);
    sigma_dt_ = sigma_dt;
    theta0_ = read(theta0, c_, "theta0");
    theta_ = theta0_;
    inv_m0_ = theta0_.cwiseInverse();
    W_ = soa::MatX(n_, c_);
    e_ = ed_ = u_ = b_ = y_ = soa::VecX::Zero(n_);
    w_ = soa::VecX(c_);
    rate_ = soa::VecX(r_);
  }

  void reset() {
    theta_ = theta0_;
    if (ls_) Pls_ = Pls0_;
  }

  // Switch on the least-squares prediction-error step (composite adaptation, see
  // controllers/adaptive.py): sqrt_r (n,) torque weights R^1/2, p0 (r,) the diagonal of
  // the initial gain, forgetting_dt = lambda_0 dt of the bounded-gain forgetting.
  void configure_ls(nb::handle sqrt_r, nb::handle p0, double forgetting_dt, bool tracking) {
    sqrt_r_ = read(sqrt_r, n_, "sqrt_r");
    Pls0_ = read(p0, r_, "p0").asDiagonal();
    Pls_ = Pls0_;
    trace_max_ = Pls0_.trace();
    forgetting_dt_ = forgetting_dt;
    tracking_ = tracking;
    ls_ = true;
    Wr_ = soa::MatX(n_, r_);
    PWt_ = soa::MatX(r_, n_);
    S_ = soa::MatX(n_, n_);
    K_ = soa::MatX(r_, n_);
    Kt_ = soa::MatX(n_, r_);
    llt_ = Eigen::LLT<soa::MatX>(n_);
    eps_ = soa::VecX(n_);
    tau_last_ = soa::VecX::Zero(n_);
  }

  // tau = W(q, qd, u) m_hat + armature u + friction(qd), u = qdd_d + K_v e' + K_p e;
  // also B^T P psi for the update at the same instant.
  void outputs(nb::handle q_d, nb::handle qd_d, nb::handle qdd_d, nb::handle q,
               nb::handle qd, nb::handle tau_out, nb::handle mhat_out) {
    Arg aqd_d, aqdd_d, aq_d;
    vec(aq_d, q_d, n_, "q_d");
    vec(aqd_d, qd_d, n_, "qd_d");
    vec(aqdd_d, qdd_d, n_, "qdd_d");
    vec(aq_, q, n_, "q");
    vec(aqd_, qd, n_, "qd");
    const MapVec Q(aq_.data(), n_), QD(aqd_.data(), n_);
    e_ = MapVec(aq_d.data(), n_) - Q;      // eq. 4.3
    ed_ = MapVec(aqd_d.data(), n_) - QD;   // eq. 4.4
    u_ = MapVec(aqdd_d.data(), n_) + kv_.cwiseProduct(ed_) + kp_.cwiseProduct(e_);
    b_.noalias() = P21_ * e_;              // B^T P psi (eq. 5.19)
    b_.noalias() += P22_ * ed_;
    soa::mass_regressor(model_, data_, Q, QD, u_, W_);
    Out tau(tau_out, nb::none(), {static_cast<size_t>(n_)});
    Out mhat(mhat_out, nb::none(), {static_cast<size_t>(r_)});
    MapOut T(tau.ptr, n_);
    T.noalias() = W_ * theta_;             // M_hat u + C_hat (eq. 5.24)
    for (int k = 0; k < n_; ++k) {
      const double v = QD[k];
      T[k] += model_.armature[k] * u_[k] + model_.viscous[k] * v +
              model_.coulomb[k] * ((v > 0.0) - (v < 0.0));
    }
    MapOut(mhat.ptr, r_) = theta_.head(r_);
    if (ls_) tau_last_ = T;
  }

  // theta += dt (Gamma W(q, qd, qdd)^T M_hat^-1 B^T P psi - sigma (theta - theta0)),
  // then the projection onto [m_min, m_max]; psi and q, qd from outputs() at this instant.
  void update(nb::handle q, nb::handle qd, nb::handle qdd) {
    Arg aqdd;
    vec(aq_, q, n_, "q");
    vec(aqd_, qd, n_, "qd");
    vec(aqdd, qdd, n_, "qdd");
    const MapVec Q(aq_.data(), n_), QD(aqd_.data(), n_);
    const MapVec QDD(aqdd.data(), n_);
    soa::mass_regressor(model_, data_, Q, QD, QDD, W_);
    if (!ls_ || tracking_) {
      w_ = theta_.cwiseProduct(inv_m0_);
      soa::mass_solve(model_, data_, Q, w_.data(), b_, y_);
      const soa::VecX g = W_.leftCols(r_).transpose() * y_;
      if (gdiag_.size())
        rate_ = gdiag_.cwiseProduct(g);
      else
        rate_.noalias() = gmat_ * g;
    } else {
      rate_.setZero();
    }
    if (sigma_dt_ > 0.0) rate_ -= sigma_dt_ * (theta_.head(r_) - theta0_.head(r_));
    theta_.head(r_) = (theta_.head(r_) + rate_).cwiseMax(lo_).cwiseMin(hi_);
    if (ls_) least_squares_step(QD, QDD);
  }

  nb::object gain() const {
    Out o(nb::none(), nb::make_tuple(r_, r_), {static_cast<size_t>(r_), static_cast<size_t>(r_)});
    Eigen::Map<soa::MatX>(o.ptr, r_, r_) = Pls_;
    return o.result();
  }

  // The prediction error of the torque applied at this instant, eps = tau - known(qd, qdd)
  // - W(q, qd, qdd) theta, weighted by R^1/2; one recursive least-squares step with
  // bounded-gain forgetting (Slotine & Li 1989), then the projection onto the bounds.
  void least_squares_step(const MapVec& QD, const MapVec& QDD) {
    eps_.noalias() = tau_last_ - W_ * theta_;
    for (int k = 0; k < n_; ++k) {
      const double v = QD[k];
      eps_[k] -= model_.armature[k] * QDD[k] + model_.viscous[k] * v +
                 model_.coulomb[k] * ((v > 0.0) - (v < 0.0));
    }
    eps_ = eps_.cwiseProduct(sqrt_r_);
    Wr_ = sqrt_r_.asDiagonal() * W_.leftCols(r_);
    PWt_.noalias() = Pls_ * Wr_.transpose();
    S_.noalias() = Wr_ * PWt_;
    S_.diagonal().array() += 1.0;
    llt_.compute(S_);                      // S = I + Wr P Wr^T, SPD
    Kt_ = PWt_.transpose();
    llt_.solveInPlace(Kt_);                // K^T = S^-1 Wr P
    K_ = Kt_.transpose();
    theta_.head(r_).noalias() += K_ * eps_;
    Pls_.noalias() -= K_ * PWt_.transpose();
    for (int i = 0; i < r_; ++i)           // keep P symmetric against round-off
      for (int j = 0; j < i; ++j) Pls_(i, j) = Pls_(j, i) = 0.5 * (Pls_(i, j) + Pls_(j, i));
    const double lam = forgetting_dt_ * (1.0 - Pls_.trace() / trace_max_);
    if (lam > 0.0) Pls_ *= 1.0 + lam;
    theta_.head(r_) = theta_.head(r_).cwiseMax(lo_).cwiseMin(hi_);
  }

  nb::object theta() const {
    Out o(nb::none(), nb::int_(c_), {static_cast<size_t>(c_)});
    MapOut(o.ptr, c_) = theta_;
    return o.result();
  }

 private:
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

  soa::Model model_;
  soa::Data data_;
  int n_, c_, r_;
  soa::VecX kp_, kv_, gdiag_, lo_, hi_, theta0_, theta_, inv_m0_, e_, ed_, u_, b_, y_, w_,
      rate_;
  soa::MatX P21_, P22_, gmat_, W_;
  double sigma_dt_ = 0.0;
  // least-squares prediction-error step (configure_ls)
  bool ls_ = false, tracking_ = true;
  soa::VecX sqrt_r_, eps_, tau_last_;
  soa::MatX Pls_, Pls0_, Wr_, PWt_, S_, K_, Kt_;
  Eigen::LLT<soa::MatX> llt_;
  double trace_max_ = 0.0, forgetting_dt_ = 0.0;
  Arg aq_, aqd_;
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
           "tracking"_a);
}
