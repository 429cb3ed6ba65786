// SOA recursions. Equation numbers: Yildiz (2014), chapter 3, unless stated.
#include "soa.hpp"

#include <cmath>

namespace soa {
namespace {

inline Mat3 skew(const Vec3& v) {
  Mat3 S;
  S << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return S;
}

// Rodrigues' formula (thesis eq. 2.14): rotation by angle t about the unit axis u.
inline Mat3 axis_angle(const Vec3& u, double t) {
  const double s = std::sin(t), c = std::cos(t), v = 1.0 - c;
  Mat3 R;
  R << c + u.x() * u.x() * v, u.x() * u.y() * v - u.z() * s, u.x() * u.z() * v + u.y() * s,
      u.y() * u.x() * v + u.z() * s, c + u.y() * u.y() * v, u.y() * u.z() * v - u.x() * s,
      u.z() * u.x() * v - u.y() * s, u.z() * u.y() * v + u.x() * s, c + u.z() * u.z() * v;
  return R;
}

// phi(k,k-1) X for a motion vector X (eq. 3.17): the linear part gains w x l.
inline Vec6 phi_motion(const Vec6& X, const Vec3& l) {
  Vec6 Y;
  Y.head<3>() = X.head<3>();
  Y.tail<3>() = X.tail<3>() + X.head<3>().cross(l);
  return Y;
}

// phi(k,k-1)^T F for a force F: the moment is carried from O_k back to O_{k-1}.
inline void phiT_force_inplace(Vec6& F, const Vec3& l) {
  F.head<3>() += l.cross(F.tail<3>());
}

// phi^T P phi for a symmetric 6x6 P, phi = [[I, 0], [-L, I]], L = skew(l), done on
// 3x3 blocks: [[A - B L + L (B^T - C L), B + L C], [B^T - C L, C]].
inline void shift_add(const Mat6& P, const Vec3& l, Mat6& out) {
  const Mat3 L = skew(l);
  const Mat3 A = P.topLeftCorner<3, 3>();
  const Mat3 B = P.topRightCorner<3, 3>();
  const Mat3 C = P.bottomRightCorner<3, 3>();
  const Mat3 BtmCL = B.transpose() - C * L;
  const Mat3 BpLC = B + L * C;
  out.topLeftCorner<3, 3>() += A - B * L + L * BtmCL;
  out.topRightCorner<3, 3>() += BpLC;
  out.bottomLeftCorner<3, 3>() += BpLC.transpose();
  out.bottomRightCorner<3, 3>() += C;
}

// H_k^T X: the joint's share of a force vector (eq. 3.35).
inline double Ht(const Model& model, const Data& data, int k, const Vec6& X) {
  return model.type[k] == kRevolute ? data.h[k].dot(X.head<3>()) : data.h[k].dot(X.tail<3>());
}

// Spatial inertia (eq. 3.38) about the body origin, world axes, from body-frame
// parameters.
inline void spatial_inertia(const Mat3& R, double m, const Vec3& mc_body, const Mat3& IO_body,
                            Mat6& M) {
  const Vec3 mc = R * mc_body;
  const Mat3 C = skew(mc);
  M.topLeftCorner<3, 3>().noalias() = R * IO_body * R.transpose();
  M.topRightCorner<3, 3>() = C;
  M.bottomLeftCorner<3, 3>() = -C;
  M.bottomRightCorner<3, 3>() = m * Mat3::Identity();
}

// Body force M A + b of a body with spatial inertia M and velocity V (eqs. 3.32, 3.40).
inline Vec6 body_force(const Mat6& M, const Vec6& V, const Vec6& A) {
  const Vec3 w = V.head<3>();
  const Vec3 mc(M(2, 4), M(0, 5), M(1, 3));  // skew(mc) sits in the top-right block
  Vec6 F = M * A;
  F.head<3>() += w.cross(M.topLeftCorner<3, 3>() * w);
  F.tail<3>() += w.cross(w.cross(mc));
  return F;
}

inline double sgn(double x) { return (x > 0.0) - (x < 0.0); }

inline double joint_friction(const Model& model, int k, double qd) {
  return model.viscous[k] * qd + model.coulomb[k] * sgn(qd);
}

inline Vec6 base_acceleration(const Model& model) {
  Vec6 A0;
  A0.head<3>().setZero();
  A0.tail<3>() = -model.gravity;  // gravity by the base-acceleration trick (notes §1)
  return A0;
}

void inertias(const Model& model, Data& data) {
  for (int k = 0; k < model.n; ++k)
    spatial_inertia(data.R[k], model.m_body[k], model.mc_body[k], model.IO_body[k], data.M[k]);
}

// Accelerations A_k (eq. 3.29) from the base acceleration A_{-1}.
void accelerations(const Model& model, Data& data, const CRefVec& qdd) {
  Vec6 Ap = base_acceleration(model);
  for (int k = 0; k < model.n; ++k) {
    Vec6 Ak = phi_motion(Ap, data.l[k]) + data.a[k];
    if (model.type[k] == kRevolute)
      Ak.head<3>() += data.h[k] * qdd[k];
    else
      Ak.tail<3>() += data.h[k] * qdd[k];
    data.A[k] = Ak;
    Ap = Ak;
  }
}

// phi_t^T F_tip added to the last body's force.
inline void add_tip_wrench(const Data& data, const double* f_tip, Vec6& F) {
  if (!f_tip) return;
  const int k = data.n - 1;
  const Vec3 n(f_tip[0], f_tip[1], f_tip[2]);
  const Vec3 f(f_tip[3], f_tip[4], f_tip[5]);
  F.head<3>() += n + (data.p_tip - data.O[k]).cross(f);
  F.tail<3>() += f;
}

}  // namespace

void resize(Model& model, int n) {
  model.n = n;
  model.type.assign(n, kRevolute);
  model.R_joint.assign(n, Mat3::Identity());
  model.p_joint.assign(n, Vec3::Zero());
  model.axis.assign(n, Vec3::UnitZ());
  model.mass.assign(n, 0.0);
  model.com.assign(n, Vec3::Zero());
  model.I_com.assign(n, Mat3::Zero());
  model.viscous.assign(n, 0.0);
  model.coulomb.assign(n, 0.0);
  model.armature.assign(n, 0.0);
}

void finalize(Model& model) {
  const int n = model.n;
  model.m_body.resize(n);
  model.mc_body.resize(n);
  model.IO_body.resize(n);
  // Parallel-axis theorem: I_O = I_c + m (|c|^2 I - c c^T).
  auto about_origin = [](double m, const Vec3& c, const Mat3& Ic) -> Mat3 {
    return Ic + m * (c.squaredNorm() * Mat3::Identity() - c * c.transpose());
  };
  for (int k = 0; k < n; ++k) {
    model.m_body[k] = model.mass[k];
    model.mc_body[k] = model.mass[k] * model.com[k];
    model.IO_body[k] = about_origin(model.mass[k], model.com[k], model.I_com[k]);
  }
  // The payload in the last body frame.
  const Vec3 c_pay = model.p_tip + model.R_tip * model.payload_com;
  const Mat3 I_pay = model.R_tip * model.payload_I_com * model.R_tip.transpose();
  model.mc_payload = model.payload_mass * c_pay;
  model.IO_payload = about_origin(model.payload_mass, c_pay, I_pay);
  if (n > 0) {
    model.m_body[n - 1] += model.payload_mass;
    model.mc_body[n - 1] += model.mc_payload;
    model.IO_body[n - 1] += model.IO_payload;
  }
}

Data::Data(const Model& model)
    : n(model.n),
      R(model.n),
      O(model.n),
      h(model.n),
      l(model.n),
      V(model.n),
      a(model.n),
      b(model.n),
      A(model.n),
      F(model.n),
      M(model.n),
      P(model.n),
      z(model.n),
      G(model.n),
      D(model.n),
      nu(model.n) {}

void kinematics(const Model& model, Data& data, const CRefVec& q) {
  Mat3 Rp = Mat3::Identity();
  Vec3 Op = Vec3::Zero();
  for (int k = 0; k < model.n; ++k) {
    const Mat3 Rj = Rp * model.R_joint[k];
    const Vec3 Oj = Op + Rp * model.p_joint[k];
    data.h[k] = Rj * model.axis[k];
    if (model.type[k] == kRevolute) {
      data.R[k].noalias() = Rj * axis_angle(model.axis[k], q[k]);
      data.O[k] = Oj;
    } else {
      data.R[k] = Rj;
      data.O[k] = Oj + data.h[k] * q[k];
    }
    data.l[k] = data.O[k] - Op;
    Rp = data.R[k];
    Op = data.O[k];
  }
  data.R_tip.noalias() = Rp * model.R_tip;
  data.p_tip = Op + Rp * model.p_tip;
}

void velocities(const Model& model, Data& data, const CRefVec& qd) {
  Vec3 wp = Vec3::Zero(), vp = Vec3::Zero();
  for (int k = 0; k < model.n; ++k) {
    const Vec3& l = data.l[k];
    const Vec3 wxl = wp.cross(l);
    Vec3 w = wp, v = vp + wxl;  // eq. 3.15 / 3.17
    Vec6& a = data.a[k];
    if (model.type[k] == kRevolute) {
      w += data.h[k] * qd[k];
      a.head<3>() = wp.cross(w);  // eq. 3.30
      a.tail<3>() = wp.cross(wxl);
    } else {
      const Vec3 hqd = data.h[k] * qd[k];
      v += hqd;
      a.head<3>().setZero();
      a.tail<3>() = wp.cross(wxl) + 2.0 * wp.cross(hqd);  // Coriolis of the slider
    }
    data.V[k].head<3>() = w;
    data.V[k].tail<3>() = v;
    wp = w;
    vp = v;
  }
}

void jacobian(const Model& model, const Data& data, RefMat J) {
  for (int k = 0; k < model.n; ++k) {
    if (model.type[k] == kRevolute) {
      J.col(k).head<3>() = data.h[k];
      J.col(k).tail<3>() = data.h[k].cross(data.p_tip - data.O[k]);  // phi(t,k) H_k
    } else {
      J.col(k).head<3>().setZero();
      J.col(k).tail<3>() = data.h[k];
    }
  }
}

void tip_twist(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd, Vec6& Vt) {
  kinematics(model, data, q);
  velocities(model, data, qd);
  const int k = model.n - 1;
  Vt = phi_motion(data.V[k], data.p_tip - data.O[k]);
}

void inverse_dynamics(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                      const CRefVec& qdd, const double* f_tip, RefVec tau) {
  const int n = model.n;
  kinematics(model, data, q);
  inertias(model, data);
  velocities(model, data, qd);
  accelerations(model, data, qdd);
  for (int k = 0; k < n; ++k) data.F[k] = body_force(data.M[k], data.V[k], data.A[k]);
  add_tip_wrench(data, f_tip, data.F[n - 1]);
  // Tip to base: F_k = phi(k+1,k)^T F_{k+1} + M_k A_k + b_k (eq. 3.32), tau = H^T F (3.35).
  for (int k = n - 1; k >= 0; --k) {
    tau[k] = Ht(model, data, k, data.F[k]) + model.armature[k] * qdd[k] +
             joint_friction(model, k, qd[k]);
    if (k > 0) {
      Vec6 Fk = data.F[k];
      phiT_force_inplace(Fk, data.l[k]);
      data.F[k - 1] += Fk;
    }
  }
}

void mass_matrix(const Model& model, Data& data, const CRefVec& q, RefMat Mq) {
  const int n = model.n;
  kinematics(model, data, q);
  inertias(model, data);
  // Composite-body inertias R_k = M_k + phi^T R_{k+1} phi, then
  // Mq(j,k) = H_j^T phi(k,j)^T R_k H_k (eq. 3.43 evaluated by recursion).
  for (int k = n - 1; k >= 0; --k) {
    data.P[k] = data.M[k];
    if (k < n - 1) shift_add(data.P[k + 1], data.l[k + 1], data.P[k]);
  }
  for (int k = 0; k < n; ++k) {
    Vec6 X = model.type[k] == kRevolute ? Vec6(data.P[k].leftCols<3>() * data.h[k])
                                         : Vec6(data.P[k].rightCols<3>() * data.h[k]);
    Mq(k, k) = Ht(model, data, k, X) + model.armature[k];
    for (int j = k - 1; j >= 0; --j) {
      phiT_force_inplace(X, data.l[j + 1]);
      Mq(j, k) = Mq(k, j) = Ht(model, data, j, X);
    }
  }
}

void forward_dynamics(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                      const CRefVec& tau, const double* f_tip, RefVec qdd) {
  const int n = model.n;
  kinematics(model, data, q);
  inertias(model, data);
  velocities(model, data, qd);
  // Tip to base (notes §1, Jain's numbering reversed): articulated inertia P,
  // gain G, innovation nu, residual force z.
  Mat6 Pplus = Mat6::Zero();
  Vec6 zplus = Vec6::Zero();
  for (int k = n - 1; k >= 0; --k) {
    Mat6& P = data.P[k];
    const Vec3 wk = data.V[k].head<3>();
    P = data.M[k];
    Vec6 z = Vec6::Zero();
    if (k < n - 1) {
      const Vec3& l = data.l[k + 1];
      shift_add(Pplus, l, P);  // P(k) = phi P+(k+1) phi^T + M(k)
      z = zplus;
      phiT_force_inplace(z, l);
    } else {
      add_tip_wrench(data, f_tip, z);
    }
    // z(k) = phi z+(k+1) + P(k) a(k) + b(k), b from eq. 3.40
    z.noalias() += P * data.a[k];
    z.head<3>() += wk.cross(data.M[k].topLeftCorner<3, 3>() * wk);
    z.tail<3>() += wk.cross(wk.cross(Vec3(data.M[k](2, 4), data.M[k](0, 5), data.M[k](1, 3))));
    const Vec6 PH = model.type[k] == kRevolute ? Vec6(P.leftCols<3>() * data.h[k])
                                                : Vec6(P.rightCols<3>() * data.h[k]);
    const double D = Ht(model, data, k, PH) + model.armature[k];
    const Vec6 G = PH / D;
    const double eps = tau[k] - joint_friction(model, k, qd[k]) - Ht(model, data, k, z);
    data.D[k] = D;
    data.G[k] = G;
    data.nu[k] = eps / D;
    Pplus.noalias() = P - G * PH.transpose();
    zplus = z + G * eps;
  }
  // Base to tip: qdd_k = nu_k - G_k^T alpha+_k, alpha_k = alpha+_k + H qdd_k + a_k.
  Vec6 Ap = base_acceleration(model);
  for (int k = 0; k < n; ++k) {
    Vec6 Ak = phi_motion(Ap, data.l[k]);
    const double qddk = data.nu[k] - data.G[k].dot(Ak);
    qdd[k] = qddk;
    if (model.type[k] == kRevolute)
      Ak.head<3>() += data.h[k] * qddk;
    else
      Ak.tail<3>() += data.h[k] * qddk;
    Ak += data.a[k];
    data.A[k] = Ak;
    Ap = Ak;
  }
}

namespace {

// Force of a unit-mass body (c = com, I_O per unit mass, body axes) moving with V, A.
inline Vec6 unit_body_force(const Mat3& R, const Vec3& c_body, const Mat3& IOu_body,
                            const Vec6& V, const Vec6& A) {
  const Vec3 c = R * c_body;
  const Mat3 IO = R * IOu_body * R.transpose();
  const Vec3 w = V.head<3>();
  Vec6 F;
  F.head<3>() = IO * A.head<3>() + c.cross(A.tail<3>()) + w.cross(IO * w);
  F.tail<3>() = A.tail<3>() + A.head<3>().cross(c) + w.cross(w.cross(c));
  return F;
}

// Column i of a regressor: H_j^T phi(i,j)^T F for every joint j inboard of body i.
inline void propagate_column(const Model& model, const Data& data, int i, Vec6 F, RefMat W,
                             int col) {
  for (int j = i; j >= 0; --j) {
    if (j < i) phiT_force_inplace(F, data.l[j + 1]);
    W(j, col) = Ht(model, data, j, F);
  }
}

}  // namespace

void mass_regressor(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                    const CRefVec& qdd, RefMat W) {
  const int n = model.n;
  kinematics(model, data, q);
  velocities(model, data, qd);
  accelerations(model, data, qdd);
  W.setZero();
  // Column i is the inverse dynamics with only link i present, at unit mass
  // (notes §2): tau = W m is exact, gravity included.
  for (int i = 0; i < n; ++i) {
    const double m = model.mass[i];
    if (m <= 0.0) continue;
    const Mat3 IOu = model.I_com[i] / m + (model.com[i].squaredNorm() * Mat3::Identity() -
                                           model.com[i] * model.com[i].transpose());
    propagate_column(model, data, i,
                     unit_body_force(data.R[i], model.com[i], IOu, data.V[i], data.A[i]), W, i);
  }
  if (W.cols() > n && model.payload_mass > 0.0) {
    const double m = model.payload_mass;
    propagate_column(model, data, n - 1,
                     unit_body_force(data.R[n - 1], model.mc_payload / m, model.IO_payload / m,
                                     data.V[n - 1], data.A[n - 1]),
                     W, n);
  }
}

void regressor(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
               const CRefVec& qdd, RefMat Y) {
  const int n = model.n;
  kinematics(model, data, q);
  velocities(model, data, qd);
  accelerations(model, data, qdd);
  Y.setZero();
  using Mat6x10 = Eigen::Matrix<double, 6, 10>;
  for (int i = 0; i < n; ++i) {
    const Mat3& R = data.R[i];
    // Body-frame kinematics: the body force is linear in pi there.
    const Vec3 w = R.transpose() * data.V[i].head<3>();
    const Vec3 dw = R.transpose() * data.A[i].head<3>();
    const Vec3 dv = R.transpose() * data.A[i].tail<3>();
    // I x = L(x) [Ixx, Ixy, Ixz, Iyy, Iyz, Izz]
    auto L = [](const Vec3& x) {
      Eigen::Matrix<double, 3, 6> Lx;
      Lx << x.x(), x.y(), x.z(), 0, 0, 0, 0, x.x(), 0, x.y(), x.z(), 0, 0, 0, x.x(), 0, x.y(),
          x.z();
      return Lx;
    };
    const Mat3 Sw = skew(w);
    Mat6x10 Ab;
    Ab.setZero();
    // moment: I dw + w x I w + mc x dv
    Ab.block<3, 3>(0, 1) = -skew(dv);
    Ab.block<3, 6>(0, 4) = L(dw) + Sw * L(w);
    // force: m dv + dw x mc + w x (w x mc)
    Ab.block<3, 1>(3, 0) = dv;
    Ab.block<3, 3>(3, 1) = skew(dw) + Sw * Sw;
    Mat6x10 B;
    B.topRows<3>().noalias() = R * Ab.topRows<3>();
    B.bottomRows<3>().noalias() = R * Ab.bottomRows<3>();
    for (int j = i; j >= 0; --j) {
      if (j < i) B.topRows<3>() += skew(data.l[j + 1]) * B.bottomRows<3>();
      const Eigen::Matrix<double, 1, 10> row = model.type[j] == kRevolute
                                                   ? data.h[j].transpose() * B.topRows<3>()
                                                   : data.h[j].transpose() * B.bottomRows<3>();
      Y.block<1, 10>(j, 10 * i) = row;
    }
  }
}

void energy(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
            double& kinetic, double& potential) {
  kinematics(model, data, q);
  inertias(model, data);
  velocities(model, data, qd);
  kinetic = 0.0;
  potential = 0.0;
  for (int k = 0; k < model.n; ++k) {
    kinetic += 0.5 * data.V[k].dot(data.M[k] * data.V[k]) +
               0.5 * model.armature[k] * qd[k] * qd[k];
    const Vec3 mc = data.R[k] * model.mc_body[k];
    potential -= model.gravity.dot(model.m_body[k] * data.O[k] + mc);
  }
}

void inertial_parameters(const Model& model, RefVec pi) {
  for (int k = 0; k < model.n; ++k) {
    const Mat3& I = model.IO_body[k];
    pi.segment<10>(10 * k) << model.m_body[k], model.mc_body[k], I(0, 0), I(0, 1), I(0, 2),
        I(1, 1), I(1, 2), I(2, 2);
  }
}

}  // namespace soa
