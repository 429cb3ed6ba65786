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

// X skew(l) without forming skew(l): column i is X (l x e_i).
inline Mat3 times_skew(const Mat3& X, const Vec3& l) {
  Mat3 Y;
  Y.col(0) = l.z() * X.col(1) - l.y() * X.col(2);
  Y.col(1) = l.x() * X.col(2) - l.z() * X.col(0);
  Y.col(2) = l.y() * X.col(0) - l.x() * X.col(1);
  return Y;
}

// skew(l) X: column j is l x X.col(j).
inline Mat3 skew_times(const Vec3& l, const Mat3& X) {
  Mat3 Y;
  for (int j = 0; j < 3; ++j) Y.col(j) = l.cross(X.col(j));
  return Y;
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

// Body force M A + b (eqs. 3.32, 3.40) of body k from its parameters: evaluated in
// body axes, where I_O and m c are constants, then rotated to world axes (cheaper than
// forming R I_O R^T and the 6x6 M).
inline Vec6 body_force(const Model& model, const Data& data, int k) {
  const Mat3& R = data.R[k];
  const Vec6& V = data.V[k];
  const Vec6& A = data.A[k];
  const Vec3 w = R.transpose() * V.head<3>();
  const Vec3 dw = R.transpose() * A.head<3>();
  const Vec3 dv = R.transpose() * A.tail<3>();
  const Vec3& mc = model.mc_body[k];
  const Mat3& IO = model.IO_body[k];
  const Vec3 n = IO * dw + mc.cross(dv) + w.cross(IO * w);
  const Vec3 f = model.m_body[k] * dv + dw.cross(mc) + w.cross(w.cross(mc));
  Vec6 F;
  F.head<3>().noalias() = R * n;
  F.tail<3>().noalias() = R * f;
  return F;
}

// ---------------------------------------------------------------- articulated-body sweep
// The tip-to-base sweep of forward_dynamics() and mass_solve() works on spatial inertias
// about a body's hinge point O_k in world axes. Every one of them, the rigid body's M(k)
// (eq. 3.38) and the articulated inertia P(k) alike, is a symmetric 6x6 matrix
// [[A, B], [B^T, C]] with A and C symmetric: it is held as its three 3x3 blocks, the
// symmetric ones by their upper triangles, so each operation below does only the
// arithmetic of the entries that differ (about half of a dense 6x6 product).

// A symmetric 3x3 matrix by its upper triangle.
struct Sym3 {
  double xx, xy, xz, yy, yz, zz;
  Vec3 operator*(const Vec3& v) const {
    return Vec3(xx * v.x() + xy * v.y() + xz * v.z(), xy * v.x() + yy * v.y() + yz * v.z(),
                xz * v.x() + yz * v.y() + zz * v.z());
  }
  double trace() const { return xx + yy + zz; }
};

struct SpatialInertia {
  Sym3 A;  // rotational block (R I_O R^T for a rigid body)
  Mat3 B;  // coupling block ([m c]x for a rigid body)
  Sym3 C;  // translational block (m 1 for a rigid body)
};

// M(k) of eq. 3.38 from the body-frame parameters (m, m c, I_O): A = R I_O R^T, B = [R m c]x,
// C = m 1. Returns the first moment R m c in world axes (the bias force needs it).
inline Vec3 rigid_inertia(const Mat3& R, double m, const Vec3& mc_body, const Mat3& IO,
                          SpatialInertia& M) {
  const Mat3 T = R * IO;  // A(i, j) = T.row(i) . R.row(j), the upper triangle only
  M.A.xx = T.row(0).dot(R.row(0));
  M.A.xy = T.row(0).dot(R.row(1));
  M.A.xz = T.row(0).dot(R.row(2));
  M.A.yy = T.row(1).dot(R.row(1));
  M.A.yz = T.row(1).dot(R.row(2));
  M.A.zz = T.row(2).dot(R.row(2));
  const Vec3 c = R * mc_body;
  M.B = skew(c);
  M.C = {m, 0.0, 0.0, m, 0.0, m};
  return c;
}

// P += phi^T Q phi (the outboard articulated inertia Q = P+(k+1) carried from O_{k+1} to
// O_k, phi = [[I, 0], [-L, I]], L = [l]x, l = O_{k+1} - O_k), by blocks:
//   A += A_Q + L B_Q^T - (B_Q + L C_Q) L,   B += B_Q + L C_Q,   C += C_Q.
inline void shift_add(const SpatialInertia& Q, const Vec3& l, SpatialInertia& P) {
  const Sym3& C = Q.C;
  Mat3 LC;  // column j: l x C.col(j)
  LC.col(0) = l.cross(Vec3(C.xx, C.xy, C.xz));
  LC.col(1) = l.cross(Vec3(C.xy, C.yy, C.yz));
  LC.col(2) = l.cross(Vec3(C.xz, C.yz, C.zz));
  const Mat3 B = Q.B + LC;
  P.B += B;
  const Mat3 LBt = skew_times(l, Q.B.transpose());
  const Mat3 BL = times_skew(B, l);  // symmetric part of LBt - BL is what A gains
  P.A.xx += Q.A.xx + LBt(0, 0) - BL(0, 0);
  P.A.xy += Q.A.xy + LBt(0, 1) - BL(0, 1);
  P.A.xz += Q.A.xz + LBt(0, 2) - BL(0, 2);
  P.A.yy += Q.A.yy + LBt(1, 1) - BL(1, 1);
  P.A.yz += Q.A.yz + LBt(1, 2) - BL(1, 2);
  P.A.zz += Q.A.zz + LBt(2, 2) - BL(2, 2);
  P.C.xx += C.xx;
  P.C.xy += C.xy;
  P.C.xz += C.xz;
  P.C.yy += C.yy;
  P.C.yz += C.yz;
  P.C.zz += C.zz;
}

// P X for a 6-vector X.
inline Vec6 times(const SpatialInertia& P, const Vec6& X) {
  const Vec3 x1 = X.head<3>(), x2 = X.tail<3>();
  Vec6 Y;
  Y.head<3>() = P.A * x1 + P.B * x2;
  Y.tail<3>() = P.B.transpose() * x1 + P.C * x2;
  return Y;
}

// S -= u v^T for vectors with u v^T symmetric (u = v / D): the upper triangle.
inline void sub_sym(Sym3& S, const Vec3& u, const Vec3& v) {
  S.xx -= u.x() * v.x();
  S.xy -= u.x() * v.y();
  S.xz -= u.x() * v.z();
  S.yy -= u.y() * v.y();
  S.yz -= u.y() * v.z();
  S.zz -= u.z() * v.z();
}

// A pivot D(k) of the articulated-body recursion counts as zero below this fraction of
// the trace of the articulated inertia block it comes from (rounding of an exact zero is
// ~1e-16 of it); NaN fails the test too.
constexpr double kPivotTol = 1e-12;

// The joint step of the tip-to-base sweep at body k (docs/references.md §1), with P = P(k)
// and z = z(k) formed: D = H P H^T, G = P H^T / D, eps = u - H^T z, nu = eps / D, and
// P <- P+ = P - G H P, z <- z+ = z + G eps. H = [h; 0] (revolute) or [0; h] (prismatic), so
// P H^T is one 3x3 block column of P times h and D one quadratic form.
inline void articulate(const Model& model, Data& data, int k, double u, SpatialInertia& P,
                       Vec6& z) {
  const Vec3& h = data.h[k];
  const bool revolute = model.type[k] == kRevolute;
  Vec3 ph1, ph2;  // P H^T
  double D, scale;
  if (revolute) {
    ph1 = P.A * h;
    ph2 = P.B.transpose() * h;
    D = h.dot(ph1);
    scale = P.A.trace();
  } else {
    ph1 = P.B * h;
    ph2 = P.C * h;
    D = h.dot(ph2);
    scale = P.C.trace();
  }
  D += model.armature[k];
  if (!(D > kPivotTol * (scale + model.armature[k])) && data.singular < 0) data.singular = k;
  const double eps = u - (revolute ? h.dot(z.head<3>()) : h.dot(z.tail<3>()));
  const double Dinv = 1.0 / D;
  const Vec3 g1 = Dinv * ph1, g2 = Dinv * ph2;
  data.D[k] = D;
  data.G[k].head<3>() = g1;
  data.G[k].tail<3>() = g2;
  data.nu[k] = eps * Dinv;
  sub_sym(P.A, g1, ph1);
  P.B.noalias() -= g1 * ph2.transpose();
  sub_sym(P.C, g2, ph2);
  z.head<3>() += eps * g1;
  z.tail<3>() += eps * g2;
}

inline double sgn(double x) { return (x > 0.0) - (x < 0.0); }

inline double joint_friction(const Model& model, int k, double qd) {
  return model.viscous[k] * qd + model.coulomb[k] * sgn(qd);
}

inline Vec6 base_acceleration(const Model& model) {
  Vec6 A0;
  A0.head<3>().setZero();
  A0.tail<3>() = -model.gravity;  // gravity by the base-acceleration trick (docs/references.md §1)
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

// The base-to-tip sweep of the articulated-body recursion (docs/references.md §1):
// qdd_k = nu_k - G_k^T alpha+_k, alpha_k = alpha+_k + H qdd_k (+ a_k with `bias`).
inline void base_to_tip(const Model& model, Data& data, Vec6 Ap, bool bias, RefVec qdd) {
  for (int k = 0; k < model.n; ++k) {
    Vec6 Ak = phi_motion(Ap, data.l[k]);
    const double qddk = data.nu[k] - data.G[k].dot(Ak);
    qdd[k] = qddk;
    if (model.type[k] == kRevolute)
      Ak.head<3>() += data.h[k] * qddk;
    else
      Ak.tail<3>() += data.h[k] * qddk;
    if (bias) Ak += data.a[k];
    data.A[k] = Ak;
    Ap = Ak;
  }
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
  model.R_joint_u1.resize(n);
  model.R_joint_u2.resize(n);
  model.axis_parent.resize(n);
  for (int k = 0; k < n; ++k) {
    const Mat3 U = skew(model.axis[k]);
    model.R_joint_u1[k] = model.R_joint[k] * U;
    model.R_joint_u2[k] = model.R_joint_u1[k] * U;
    model.axis_parent[k] = model.R_joint[k] * model.axis[k];
  }
  model.axis_index.assign(n, -1);
  model.axis_sign.assign(n, 1.0);
  model.joint_parallel.resize(n);
  for (int k = 0; k < n; ++k) {
    const Vec3& u = model.axis[k];
    for (int i = 0; i < 3; ++i)
      if (std::abs(u[i]) == 1.0 && u[(i + 1) % 3] == 0.0 && u[(i + 2) % 3] == 0.0) {
        model.axis_index[k] = i;
        model.axis_sign[k] = u[i];
      }
    model.joint_parallel[k] = model.R_joint[k] == Mat3::Identity();
  }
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
  // Most robots have joint frames parallel to their parent (R_joint = I) and axes along
  // a frame axis; both cases skip 3x3 products (half the cost of this sweep at 6 DOF).
  static const Mat3 kIdentity = Mat3::Identity();
  Mat3 Rj;
  Vec3 Op = Vec3::Zero();
  for (int k = 0; k < model.n; ++k) {
    const Mat3& Rp = k == 0 ? kIdentity : data.R[k - 1];
    const bool parallel = model.joint_parallel[k] != 0;
    Vec3 Oj = Op;
    Oj.noalias() += Rp * model.p_joint[k];
    const int ax = model.axis_index[k];  // the frame axis u lies along, exactly, if any
    const double sign = model.axis_sign[k];
    // Rj = Rp R_joint (a reference to Rp itself when R_joint = I: no copy); a revolute
    // joint about a general axis uses Rodrigues' form below instead.
    const bool revolute = model.type[k] == kRevolute;
    if (!parallel && (ax >= 0 || !revolute)) Rj.noalias() = Rp * model.R_joint[k];
    const Mat3& RJ = parallel ? Rp : Rj;
    if (ax >= 0) {
      // Axis along a frame axis: RJ rotated in closed form.
      data.h[k] = sign * RJ.col(ax);
    } else {
      data.h[k].noalias() = Rp * model.axis_parent[k];
    }
    if (revolute) {
      Mat3& R = data.R[k];
      const double c = std::cos(q[k]), s = std::sin(q[k]);
      if (ax >= 0) {
        // Rj * (rotation by q about frame axis ax), eq. 2.14 for a unit axis.
        const double sa = sign * s;
        const int i1 = ax == 2 ? 0 : ax + 1, i2 = i1 == 2 ? 0 : i1 + 1;
        R.col(ax) = RJ.col(ax);
        R.col(i1) = c * RJ.col(i1) + sa * RJ.col(i2);
        R.col(i2) = c * RJ.col(i2) - sa * RJ.col(i1);
      } else {
        const Mat3 Rl = model.R_joint[k] + s * model.R_joint_u1[k] +
                        (1.0 - c) * model.R_joint_u2[k];
        R.noalias() = Rp * Rl;
      }
      data.O[k] = Oj;
    } else {
      data.R[k] = RJ;
      data.O[k] = Oj + data.h[k] * q[k];
    }
    data.l[k] = data.O[k] - Op;
    Op = data.O[k];
  }
  const int t = model.n - 1;
  data.R_tip.noalias() = data.R[t] * model.R_tip;
  data.p_tip = Op + data.R[t] * model.p_tip;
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
  velocities(model, data, qd);
  accelerations(model, data, qdd);
  for (int k = 0; k < n; ++k) data.F[k] = body_force(model, data, k);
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
  // Composite body k (bodies k..n-1) is one rigid body: mass m, first moment mc and
  // rotational inertia I about O_k, world axes; that is the 6x6 composite inertia
  // R_k = M_k + phi^T R_{k+1} phi of eq. 3.43 held as 3x3 blocks.
  double m = 0.0;
  Vec3 mc = Vec3::Zero();
  Mat3 I = Mat3::Zero();
  for (int k = n - 1; k >= 0; --k) {
    if (k < n - 1) {
      // Reference point O_{k+1} -> O_k, l = O_{k+1} - O_k (parallel-axis theorem):
      // I += 2 (l.mc) E - l mc^T - mc l^T + m (|l|^2 E - l l^T);  mc += m l.
      const Vec3& l = data.l[k + 1];
      const Mat3 lc = l * mc.transpose();
      I.noalias() -= lc + lc.transpose() + m * (l * l.transpose());
      I.diagonal().array() += 2.0 * l.dot(mc) + m * l.squaredNorm();
      mc += m * l;
    }
    const Mat3& R = data.R[k];
    m += model.m_body[k];
    mc.noalias() += R * model.mc_body[k];
    I.noalias() += R * model.IO_body[k] * R.transpose();
    // Column k: the force R_k H_k at O_k, then with its moment carried to the base
    // origin, so that M(j,k) = S_j^T F0_k with S_j = H_j referred to the base origin
    // (phi(k,j)^T of eq. 3.43 in one step, no serial recursion down the chain).
    const Vec3& hk = data.h[k];
    const Vec3& Ok = data.O[k];
    Vec6& F0 = data.z[k];
    Vec6& S = data.G[k];
    if (model.type[k] == kRevolute) {
      F0.tail<3>() = hk.cross(mc);
      F0.head<3>().noalias() = I * hk;
      S.head<3>() = hk;
      S.tail<3>() = Ok.cross(hk);
    } else {
      F0.head<3>() = mc.cross(hk);
      F0.tail<3>() = m * hk;
      S.head<3>().setZero();
      S.tail<3>() = hk;
    }
    // Diagonal from the local moment (no cancellation against O_k x f).
    Mq(k, k) = (model.type[k] == kRevolute ? hk.dot(F0.head<3>()) : hk.dot(F0.tail<3>())) +
               model.armature[k];
    F0.head<3>() += Ok.cross(F0.tail<3>());
  }
  for (int k = 1; k < n; ++k) {
    const Vec6& F0 = data.z[k];
    for (int j = 0; j < k; ++j) Mq(j, k) = Mq(k, j) = data.G[j].dot(F0);
  }
}

void forward_dynamics(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                      const CRefVec& tau, const double* f_tip, RefVec qdd) {
  const int n = model.n;
  data.singular = -1;
  kinematics(model, data, q);
  velocities(model, data, qd);
  // Tip to base (docs/references.md §1, Jain's numbering reversed): articulated inertia P,
  // gain G, innovation nu, residual force z. P and M live only in this sweep; after
  // articulate(), P and z hold P+(k) and z+(k) for the next body inboard.
  SpatialInertia buf[2];  // P(k) and P+(k+1), swapping roles each body (no copy)
  Vec6 zplus;
  for (int k = n - 1; k >= 0; --k) {
    SpatialInertia& P = buf[k & 1];
    const SpatialInertia& Pplus = buf[(k + 1) & 1];
    const Vec3 c = rigid_inertia(data.R[k], model.m_body[k], model.mc_body[k],
                                 model.IO_body[k], P);
    const Vec3 w = data.V[k].head<3>();
    // b(k) of eq. 3.40 from the body's own M(k), before P accumulates the outboard bodies.
    Vec6 z;
    z.head<3>() = w.cross(P.A * w);
    z.tail<3>() = w.cross(w.cross(c));
    if (k < n - 1) {
      const Vec3& l = data.l[k + 1];
      shift_add(Pplus, l, P);  // P(k) = phi P+(k+1) phi^T + M(k)
      phiT_force_inplace(zplus, l);
      z += zplus;
    } else {
      add_tip_wrench(data, f_tip, z);
    }
    z += times(P, data.a[k]);  // z(k) = phi z+(k+1) + P(k) a(k) + b(k)
    articulate(model, data, k, tau[k] - joint_friction(model, k, qd[k]), P, z);
    zplus = z;
  }
  base_to_tip(model, data, base_acceleration(model), true, qdd);
}

void mass_solve(const Model& model, Data& data, const CRefVec& q, const double* scale,
                const CRefVec& b, RefVec y) {
  const int n = model.n;
  data.singular = -1;
  kinematics(model, data, q);
  const double sp = model.payload_mass > 0.0 ? scale[n] : 0.0;
  SpatialInertia buf[2];  // P(k) and P+(k+1), as in forward_dynamics()
  Vec6 zplus;
  for (int k = n - 1; k >= 0; --k) {
    SpatialInertia& P = buf[k & 1];
    const SpatialInertia& Pplus = buf[(k + 1) & 1];
    double m = model.m_body[k];
    Vec3 mc = model.mc_body[k];
    Mat3 IO = model.IO_body[k];
    if (k == n - 1 && model.payload_mass > 0.0) {  // link and payload scale apart
      m = scale[k] * (m - model.payload_mass) + sp * model.payload_mass;
      mc = scale[k] * (mc - model.mc_payload) + sp * model.mc_payload;
      IO = scale[k] * (IO - model.IO_payload) + sp * model.IO_payload;
    } else {
      m *= scale[k];
      mc *= scale[k];
      IO *= scale[k];
    }
    rigid_inertia(data.R[k], m, mc, IO, P);
    Vec6 z = Vec6::Zero();
    if (k < n - 1) {
      const Vec3& l = data.l[k + 1];
      shift_add(Pplus, l, P);
      phiT_force_inplace(zplus, l);
      z = zplus;
    }
    articulate(model, data, k, b[k], P, z);
    zplus = z;
  }
  base_to_tip(model, data, Vec6::Zero(), false, y);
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
  // (docs/references.md §2): tau = W m is exact, gravity included.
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
  // S_j = H_j referred to the base origin: [h; O x h] (revolute) or [0; h] (prismatic).
  for (int j = 0; j < n; ++j) {
    if (model.type[j] == kRevolute) {
      data.G[j].head<3>() = data.h[j];
      data.G[j].tail<3>() = data.O[j].cross(data.h[j]);
    } else {
      data.G[j].head<3>().setZero();
      data.G[j].tail<3>() = data.h[j];
    }
  }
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
    // Moments about the base origin, so that Y(j, .) = S_j^T B for every j <= i at once
    // (phi(i,j)^T in one step, as in mass_matrix()).
    B.topRows<3>().noalias() += skew(data.O[i]) * B.bottomRows<3>();
    for (int j = 0; j <= i; ++j) Y.block<1, 10>(j, 10 * i).noalias() = data.G[j].transpose() * B;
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
