// The adaptive computed-torque law (thesis eqs. 5.19 and 5.24) as a pure C++ class on the
// SOA core: shared by the nanobind binding controllers._adaptive_native.ActcKernel
// (controllers/cpp/adaptive_native.cpp, the compiled step of controllers.AdaptiveCTC) and
// the native kernel of the block (controllers/cpp/kernels.cpp), so both run the very same
// operations and agree bit for bit. controllers/adaptive.py keeps the same law in numpy as
// the readable reference.
//
// No Python here and no allocation after construction (configure_ls sizes the
// least-squares workspace once).
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>

#include <stdexcept>
#include <utility>

#include "soa.hpp"

namespace soacosim {

class ActcCore {
 public:
  using MapVec = Eigen::Map<const soa::VecX>;
  using MapOut = Eigen::Map<soa::VecX>;

  // gdiag: (r,) diagonal of Gamma*dt, or (size 0 and) gmat: (r, r) Gamma*dt; P21, P22: (n, n)
  // blocks of P; lo, hi: (r,) bounds; theta0: (c,) the model's mass parameters.
  ActcCore(soa::Model model, soa::VecX kp, soa::VecX kv, soa::MatX P21, soa::MatX P22,
           soa::VecX gdiag, soa::MatX gmat, soa::VecX lo, soa::VecX hi, double sigma_dt,
           soa::VecX theta0, int adapted)
      : model_(std::move(model)), data_(model_), n_(model_.n) {
    c_ = n_ + (model_.payload_mass > 0.0 ? 1 : 0);
    r_ = adapted;
    if (r_ < 1 || r_ > c_) throw std::invalid_argument("adapted count out of range");
    kp_ = std::move(kp);
    kv_ = std::move(kv);
    P21_ = std::move(P21);
    P22_ = std::move(P22);
    gdiag_ = std::move(gdiag);
    gmat_ = std::move(gmat);
    lo_ = std::move(lo);
    hi_ = std::move(hi);
    sigma_dt_ = sigma_dt;
    theta0_ = std::move(theta0);
    theta_ = theta0_;
    inv_m0_ = theta0_.cwiseInverse();
    W_ = soa::MatX(n_, c_);
    e_ = ed_ = u_ = b_ = y_ = soa::VecX::Zero(n_);
    w_ = soa::VecX(c_);
    rate_ = soa::VecX(r_);
    g_ = soa::VecX(r_);
  }

  int dof() const { return n_; }
  int columns() const { return c_; }
  int adapted() const { return r_; }
  bool least_squares() const { return ls_; }

  void reset() {
    theta_ = theta0_;
    if (ls_) Pls_ = Pls0_;
  }

  // Switch on the least-squares prediction-error step (composite adaptation, see
  // controllers/adaptive.py): sqrt_r (n,) torque weights R^1/2, p0 (r,) the diagonal of
  // the initial gain, forgetting_dt = lambda_0 dt of the bounded-gain forgetting.
  void configure_ls(soa::VecX sqrt_r, const soa::VecX& p0, double forgetting_dt,
                    bool tracking) {
    sqrt_r_ = std::move(sqrt_r);
    Pls0_ = p0.asDiagonal();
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
  // also B^T P psi for the update at the same instant. Inputs are finite (the callers
  // check them).
  void outputs(const double* q_d, const double* qd_d, const double* qdd_d, const double* q,
               const double* qd, double* tau, double* mhat) {
    const MapVec Q(q, n_), QD(qd, n_);
    e_ = MapVec(q_d, n_) - Q;              // eq. 4.3
    ed_ = MapVec(qd_d, n_) - QD;           // eq. 4.4
    u_ = MapVec(qdd_d, n_) + kv_.cwiseProduct(ed_) + kp_.cwiseProduct(e_);
    b_.noalias() = P21_ * e_;              // B^T P psi (eq. 5.19)
    b_.noalias() += P22_ * ed_;
    soa::mass_regressor(model_, data_, Q, QD, u_, W_);
    MapOut T(tau, n_);
    T.noalias() = W_ * theta_;             // M_hat u + C_hat (eq. 5.24)
    for (int k = 0; k < n_; ++k) {
      const double v = QD[k];
      T[k] += model_.armature[k] * u_[k] + model_.viscous[k] * v +
              model_.coulomb[k] * ((v > 0.0) - (v < 0.0));
    }
    MapOut(mhat, r_) = theta_.head(r_);
    if (ls_) tau_last_ = T;
  }

  // theta += dt (Gamma W(q, qd, qdd)^T M_hat^-1 B^T P psi - sigma (theta - theta0)),
  // then the projection onto [m_min, m_max]; psi from outputs() at this instant.
  void update(const double* q, const double* qd, const double* qdd) {
    const MapVec Q(q, n_), QD(qd, n_), QDD(qdd, n_);
    soa::mass_regressor(model_, data_, Q, QD, QDD, W_);
    if (!ls_ || tracking_) {
      w_ = theta_.cwiseProduct(inv_m0_);
      soa::mass_solve(model_, data_, Q, w_.data(), b_, y_);
      g_.noalias() = W_.leftCols(r_).transpose() * y_;
      if (gdiag_.size())
        rate_ = gdiag_.cwiseProduct(g_);
      else
        rate_.noalias() = gmat_ * g_;
    } else {
      rate_.setZero();
    }
    if (sigma_dt_ > 0.0) rate_ -= sigma_dt_ * (theta_.head(r_) - theta0_.head(r_));
    theta_.head(r_) = (theta_.head(r_) + rate_).cwiseMax(lo_).cwiseMin(hi_);
    if (ls_) least_squares_step(QD, QDD);
  }

  const soa::VecX& theta() const { return theta_; }
  const soa::MatX& gain() const { return Pls_; }

  // Set the estimates (c,) and, with the least-squares step, its gain (r, r): the state
  // another instance of the same law reached (cosim.core.native_kernels.sync_back).
  void set_state(const double* theta, const double* gain) {
    theta_ = MapVec(theta, c_);
    if (ls_ && gain) Pls_ = Eigen::Map<const soa::MatX>(gain, r_, r_);
  }

 private:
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

  soa::Model model_;
  soa::Data data_;
  int n_, c_, r_;
  soa::VecX kp_, kv_, gdiag_, lo_, hi_, theta0_, theta_, inv_m0_, e_, ed_, u_, b_, y_, w_,
      rate_, g_;
  soa::MatX P21_, P22_, gmat_, W_;
  double sigma_dt_ = 0.0;
  // least-squares prediction-error step (configure_ls)
  bool ls_ = false, tracking_ = true;
  soa::VecX sqrt_r_, eps_, tau_last_;
  soa::MatX Pls_, Pls0_, Wr_, PWt_, S_, K_, Kt_;
  Eigen::LLT<soa::MatX> llt_;
  double trace_max_ = 0.0, forgetting_dt_ = 0.0;
};

}  // namespace soacosim
