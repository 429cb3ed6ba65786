// Spatial Operator Algebra (SOA) dynamics of a serial chain: Model / Data split.
//
// Notation follows Yildiz (2014), chapter 3, and Rodriguez, Jain & Kreutz-Delgado
// (IJRR 10(4), 1991). Every spatial vector is [angular; linear], expressed in world
// (base) axes and referred to the hinge point O_k of body k, so that
//   V_k = phi(k,k-1) V_{k-1} + H_k qd_k                         (eq. 3.10)
//   phi(k,k-1) = [[I, 0], [-l~, I]],  l = O_k - O_{k-1}          (eq. 3.17)
// Bodies are numbered 0 (next to the base) .. n-1 (carries the flange).
//
// Model holds what never changes during a simulation; Data is the preallocated
// workspace. No function below allocates on the heap.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <vector>

namespace soa {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using VecX = Eigen::VectorXd;
// Row-major so that numpy (C-order) buffers map onto outputs without a copy.
using MatX = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RefVec = Eigen::Ref<VecX>;
using CRefVec = Eigen::Ref<const VecX>;
using RefMat = Eigen::Ref<MatX>;

enum JointType : int { kRevolute = 0, kPrismatic = 1 };

// Immutable description of the robot. Fill the "description" fields, then call
// finalize() once; the algorithms read only the derived fields.
struct Model {
  int n = 0;
  // --- description -------------------------------------------------------
  std::vector<int> type;       // JointType per joint
  std::vector<Mat3> R_joint;   // joint frame orientation in the parent body frame
  std::vector<Vec3> p_joint;   // joint frame origin in the parent body frame
  std::vector<Vec3> axis;      // unit joint axis in the joint frame
  std::vector<double> mass;    // link mass
  std::vector<Vec3> com;       // link centre of mass in the body frame
  std::vector<Mat3> I_com;     // link inertia about its CoM, body axes
  Mat3 R_tip = Mat3::Identity();  // flange frame in the last body frame
  Vec3 p_tip = Vec3::Zero();
  Vec3 gravity = Vec3(0.0, 0.0, -9.81);
  double payload_mass = 0.0;   // rigidly attached to the flange
  Vec3 payload_com = Vec3::Zero();             // flange frame
  Mat3 payload_I_com = Mat3::Zero();           // about the payload CoM, flange axes
  std::vector<double> viscous, coulomb, armature;  // per joint
  // --- derived by finalize() --------------------------------------------
  // Rigid-body parameters about the body origin in body axes, payload merged
  // into the last body: the per-link terms of eq. 3.38.
  std::vector<double> m_body;
  std::vector<Vec3> mc_body;
  std::vector<Mat3> IO_body;
  // Payload alone (for the mass regressor), about the last body origin.
  Vec3 mc_payload = Vec3::Zero();
  Mat3 IO_payload = Mat3::Zero();
  // Rodrigues (eq. 2.14) folded into the joint frame, for general joint axes u:
  // R_joint Rot(u, q) = R_joint + sin q R_joint [u]x + (1 - cos q) R_joint [u]x^2.
  std::vector<Mat3> R_joint_u1, R_joint_u2;
  std::vector<Vec3> axis_parent;  // R_joint u: the axis in the parent body frame
  // Joint structure, found once here rather than in every kinematics() call: the frame
  // axis (0, 1, 2) the unit joint axis u lies along exactly (-1: a general axis), the sign
  // of u on it, and whether the joint frame is parallel to its parent's (R_joint = I).
  std::vector<int> axis_index;
  std::vector<double> axis_sign;
  std::vector<unsigned char> joint_parallel;
};

// Resize a model's description vectors for n joints (identity frames, zero inertia).
void resize(Model& model, int n);
// Compute the derived fields from the description. Call after any change.
void finalize(Model& model);

// Preallocated workspace, one per thread of use.
struct Data {
  explicit Data(const Model& model);
  int n;
  std::vector<Mat3> R;   // body orientation (world)
  std::vector<Vec3> O;   // body origin = hinge point (world)
  std::vector<Vec3> h;   // joint axis (world)
  std::vector<Vec3> l;   // O_k - O_{k-1}; O_{-1} = base origin
  Mat3 R_tip;            // flange orientation (world)
  Vec3 p_tip;            // flange origin (world)
  std::vector<Vec6> V, a, b, A, F;  // velocity, bias accel, bias force, accel, force
  std::vector<Mat6> M;   // spatial inertia about O_k, world axes (eq. 3.38)
  std::vector<Mat6> P;   // articulated / composite inertia
  std::vector<Vec6> z, G;
  std::vector<double> D, nu;
  // Set by forward_dynamics() and mass_solve(): the index of the tip-most body whose
  // articulated inertia about its joint axis, D(k), is not positive (relative to the
  // body's articulated inertia), i.e. the mass matrix is singular and the result is not
  // finite; -1 when every pivot was positive. The bindings (and the FMU) read it instead
  // of throwing from the core.
  int singular = -1;
  std::vector<Vec6> Mpay;   // scratch: payload unit-mass force (regressor)
  Mat6 M_payload;
};

// Forward kinematics: R, O, h, l and the flange pose. (section 3.2)
void kinematics(const Model& model, Data& data, const CRefVec& q);

// Velocities V_k (eq. 3.10) and bias accelerations a_k (eq. 3.30), bias forces b_k
// (eq. 3.40) and spatial inertias M_k (eq. 3.38). Needs kinematics().
void velocities(const Model& model, Data& data, const CRefVec& qd);

// Tip Jacobian J = phi_t phi H (eq. 3.22), 6 x n, [angular; linear] of the flange
// origin in world axes. Needs kinematics().
void jacobian(const Model& model, const Data& data, RefMat J);

// Flange twist V_t = phi_t V_n (eq. 3.18): [angular; linear velocity of the flange
// origin], world axes.
void tip_twist(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd, Vec6& Vt);

// tau = M(q) qdd + C(q, qd) + J^T F_tip + friction + armature*qdd
// by the Newton-Euler recursion (eqs. 3.29, 3.32, 3.35, 3.42). Gravity enters as
// the base acceleration -g. F_tip is the wrench the flange exerts on its
// environment, [torque about the flange origin; force], world axes; may be null.
void inverse_dynamics(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                      const CRefVec& qdd, const double* f_tip, RefVec tau);

// Generalized mass matrix (eq. 3.43) by the composite-body recursion, armature
// on the diagonal.
void mass_matrix(const Model& model, Data& data, const CRefVec& q, RefMat Mq);

// O(n) forward dynamics by the articulated-body inertia / innovations recursion
// (Rodriguez-Jain-Kreutz-Delgado 1991; Jain 2011 section 5.2).
void forward_dynamics(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                      const CRefVec& tau, const double* f_tip, RefVec qdd);

// y = M_hat(q)^-1 b, where M_hat is the mass matrix with link i's mass, first moment and
// inertia scaled by scale[i] (the payload by scale[n] when the model has one; armature
// unscaled): the articulated-body recursion at zero velocity and gravity used as an
// O(n) solver (Rodriguez-Jain-Kreutz-Delgado 1991, M^-1 = [I - H psi K]^T D^-1 [...]).
// This is M_hat^-1 of the masses-only model m_hat = scale * m (adaptive control,
// thesis eq. 5.19) without forming or factoring M_hat.
void mass_solve(const Model& model, Data& data, const CRefVec& q, const double* scale,
                const CRefVec& b, RefVec y);

// Masses-only regressor W (n x (n + has_payload)): tau_rigid = W m, each link's
// inertia scaling with its mass, gravity included. Friction and armature excluded.
void mass_regressor(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
                    const CRefVec& qdd, RefMat W);

// Full regressor Y (n x 10n): tau_rigid = Y pi, pi_k = [m, m c, Ixx, Ixy, Ixz, Iyy,
// Iyz, Izz] about the body origin in body axes (Atkeson, An & Hollerbach 1986),
// payload merged into the last link.
void regressor(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
               const CRefVec& qdd, RefMat Y);

// Kinetic and potential energy (armature included in the kinetic part).
void energy(const Model& model, Data& data, const CRefVec& q, const CRefVec& qd,
            double& kinetic, double& potential);

// Standard parameter vector pi (10n) of the model, in regressor() order.
void inertial_parameters(const Model& model, RefVec pi);

}  // namespace soa
