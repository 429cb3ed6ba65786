// nanobind bindings: one C++ call per query, numpy in and out.
//
// Inputs are checked here (shape, finiteness) so a Python call costs one crossing;
// physical parameters are checked once, in plant/robot.py, when a model is built.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "nb_support.hpp"
#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using namespace soa_nb;

class Core {
 public:
  soa::Model model;
  soa::Data data;
  size_t n;

  explicit Core(nb::dict d, std::vector<std::string> names)
      : model(model_from_description(d)),
        data(model),
        n(model.n),
        link_names(std::move(names)),
        zero(soa::VecX::Zero(model.n)),
        shape_n(nb::int_(n)),
        shape_nn(nb::make_tuple(n, n)),
        shape_6n(nb::make_tuple(6, n)),
        shape_W(nb::make_tuple(n, mass_columns())),
        shape_Y(nb::make_tuple(n, 10 * n)),
        shape_fk(nb::make_tuple(n + 1, 4, 4)),
        shape_44(nb::make_tuple(4, 4)),
        shape_6(nb::int_(6)),
        shape_10n(nb::int_(10 * n)) {}

  std::vector<std::string> link_names;  // for error messages only
  soa::VecX zero;  // qd = 0 / qdd = 0 without an allocation per call
  nb::object shape_n, shape_nn, shape_6n, shape_W, shape_Y, shape_fk, shape_44, shape_6,
      shape_10n;

  const double* tip(nb::handle f_tip, Arg& keep) {
    if (f_tip.is_none()) return nullptr;
    vec(keep, f_tip, 6, "f_tip");
    return keep.data();
  }

  // After forward_dynamics / mass_solve: a zero articulated-body pivot means a singular
  // mass matrix and a non-finite result; raise naming the body instead of returning NaN.
  void check_pivots(const char* what) const {
    const int k = data.singular;
    if (k < 0) return;
    const std::string link = static_cast<size_t>(k) < link_names.size()
                                 ? "'" + link_names[k] + "'"
                                 : "#" + std::to_string(k);
    throw nb::value_error((std::string(what) + ": the mass matrix is singular at this q: link " +
                           link + " (with everything outboard of it) has no inertia about "
                           "its joint axis, articulated-body pivot D = " +
                           std::to_string(data.D[k]) +
                           "; give the link mass and inertia off the axis, or armature")
                              .c_str());
  }

  nb::object inverse_dynamics(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle f_tip,
                              nb::handle out) {
    Arg aq, av, aa, af;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    vec(aa, qdd, n, "qdd");
    const double* f = tip(f_tip, af);
    Out o(out, shape_n, {n});
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                          MapVec(aa.data(), n), f, MapOut(o.ptr, n));
    return o.result();
  }

  nb::object mass_solve(nb::handle q, nb::handle b, nb::handle scale, nb::handle out) {
    Arg aq, ab, as;
    vec(aq, q, n, "q");
    vec(ab, b, n, "b");
    const size_t c = mass_columns();
    vec(as, scale, c, "mass_scale");
    for (size_t i = 0; i < c; ++i)
      if (!(as.data()[i] > 0.0))
        throw nb::value_error(("mass_scale[" + std::to_string(i) + "] must be > 0, got " +
                               std::to_string(as.data()[i]))
                                  .c_str());
    Out o(out, shape_n, {n});
    soa::mass_solve(model, data, MapVec(aq.data(), n), as.data(), MapVec(ab.data(), n),
                    MapOut(o.ptr, n));
    check_pivots("mass_solve");
    return o.result();
  }

  nb::object forward_dynamics(nb::handle q, nb::handle qd, nb::handle tau, nb::handle f_tip,
                              nb::handle out) {
    Arg aq, av, at, af;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    vec(at, tau, n, "tau");
    const double* f = tip(f_tip, af);
    Out o(out, shape_n, {n});
    soa::forward_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                          MapVec(at.data(), n), f, MapOut(o.ptr, n));
    check_pivots("forward_dynamics");
    return o.result();
  }

  nb::object bias_forces(nb::handle q, nb::handle qd, nb::handle out) {
    Arg aq, av;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    Out o(out, shape_n, {n});
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), zero,
                          nullptr, MapOut(o.ptr, n));
    return o.result();
  }

  nb::object gravity_torques(nb::handle q, nb::handle out) {
    Arg aq;
    vec(aq, q, n, "q");
    Out o(out, shape_n, {n});
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), zero, zero, nullptr,
                          MapOut(o.ptr, n));
    return o.result();
  }

  nb::object mass_matrix(nb::handle q, nb::handle out) {
    Arg aq;
    vec(aq, q, n, "q");
    Out o(out, shape_nn, {n, n});
    soa::mass_matrix(model, data, MapVec(aq.data(), n), MapMat(o.ptr, n, n));
    return o.result();
  }

  nb::object jacobian(nb::handle q, nb::handle out) {
    Arg aq;
    vec(aq, q, n, "q");
    Out o(out, shape_6n, {6, n});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    soa::jacobian(model, data, MapMat(o.ptr, 6, n));
    return o.result();
  }

  nb::object tip_twist(nb::handle q, nb::handle qd) {
    Arg aq, av;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    Out o(nb::none(), shape_6, {6});
    soa::Vec6 Vt;
    soa::tip_twist(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), Vt);
    std::memcpy(o.ptr, Vt.data(), 6 * sizeof(double));
    return o.result();
  }

  static void pose(const soa::Mat3& R, const soa::Vec3& p, double* T) {
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) T[4 * i + j] = R(i, j);
      T[4 * i + 3] = p[i];
    }
    T[12] = T[13] = T[14] = 0.0;
    T[15] = 1.0;
  }

  nb::object forward_kinematics(nb::handle q) {
    Arg aq;
    vec(aq, q, n, "q");
    Out o(nb::none(), shape_fk, {n + 1, 4, 4});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    for (size_t k = 0; k < n; ++k) pose(data.R[k], data.O[k], o.ptr + 16 * k);
    pose(data.R_tip, data.p_tip, o.ptr + 16 * n);
    return o.result();
  }

  nb::object tip_pose(nb::handle q) {
    Arg aq;
    vec(aq, q, n, "q");
    Out o(nb::none(), shape_44, {4, 4});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    pose(data.R_tip, data.p_tip, o.ptr);
    return o.result();
  }

  // The flange positions of many configurations (the rows of `q`) in one crossing:
  // metrics.flange_paths over a whole log (20 001 rows) instead of a tip_pose call per row.
  // The same kinematics as tip_pose, so the same bits.
  nb::object tip_positions(nb::handle q) {
    Arg aq;
    aq.acquire(q, "q");
    if (aq.ndim() != 2 || aq.shape(1) != n)
      throw nb::value_error(("q must have shape (m, " + std::to_string(n) + "), got " +
                             aq.shape_str())
                                .c_str());
    const size_t rows = aq.shape(0);
    const double* Q = aq.data();
    for (size_t i = 0; i < rows * n; ++i)
      if (!std::isfinite(Q[i]))
        throw nb::value_error(("q[" + std::to_string(i / n) + ", " + std::to_string(i % n) +
                               "] is not finite (" + std::to_string(Q[i]) + ")")
                                  .c_str());
    Out o(nb::none(), nb::make_tuple(rows, 3), {rows, 3});
    for (size_t i = 0; i < rows; ++i) {
      soa::kinematics(model, data, MapVec(Q + i * n, n));
      std::memcpy(o.ptr + 3 * i, data.p_tip.data(), 3 * sizeof(double));
    }
    return o.result();
  }

  size_t mass_columns() const { return n + (model.payload_mass > 0.0 ? 1 : 0); }

  nb::object mass_regressor(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle out) {
    Arg aq, av, aa;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    vec(aa, qdd, n, "qdd");
    const size_t c = mass_columns();
    Out o(out, shape_W, {n, c});
    soa::mass_regressor(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                        MapVec(aa.data(), n), MapMat(o.ptr, n, c));
    return o.result();
  }

  nb::object regressor(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle out) {
    Arg aq, av, aa;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    vec(aa, qdd, n, "qdd");
    Out o(out, shape_Y, {n, 10 * n});
    soa::regressor(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                   MapVec(aa.data(), n), MapMat(o.ptr, n, 10 * n));
    return o.result();
  }

  std::pair<double, double> energy(nb::handle q, nb::handle qd) {
    Arg aq, av;
    vec(aq, q, n, "q");
    vec(av, qd, n, "qd");
    double T = 0.0, V = 0.0;
    soa::energy(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), T, V);
    return {T, V};
  }

  nb::object inertial_parameters() {
    Out o(nb::none(), shape_10n, {10 * n});
    soa::inertial_parameters(model, MapOut(o.ptr, 10 * n));
    return o.result();
  }

  // Native timing for bench/: median-free mean ns per call of one algorithm over
  // `reps` calls on fixed random-ish inputs, measured entirely in C++.
  double time_native(const std::string& which, int reps) {
    const soa::VecX ones = soa::VecX::Ones(mass_columns());
    soa::VecX q = soa::VecX::LinSpaced(n, 0.1, 0.7), qd = soa::VecX::LinSpaced(n, -0.5, 0.4),
              x = soa::VecX::LinSpaced(n, 0.3, -0.2), out(n);
    soa::MatX Mq(n, n), W(n, mass_columns()), Y(n, 10 * n);
    volatile double sink = 0.0;
    auto t0 = std::chrono::steady_clock::now();
    for (int r = 0; r < reps; ++r) {
      q[0] += 1e-9;  // keep the compiler from hoisting the call
      if (which == "inverse_dynamics")
        soa::inverse_dynamics(model, data, q, qd, x, nullptr, out);
      else if (which == "forward_dynamics")
        soa::forward_dynamics(model, data, q, qd, x, nullptr, out);
      else if (which == "mass_matrix")
        soa::mass_matrix(model, data, q, Mq);
      else if (which == "mass_regressor")
        soa::mass_regressor(model, data, q, qd, x, W);
      else if (which == "mass_solve")
        soa::mass_solve(model, data, q, ones.data(), x, out);
      else if (which == "regressor")
        soa::regressor(model, data, q, qd, x, Y);
      else if (which == "kinematics")
        soa::kinematics(model, data, q);
      else if (which == "energy") {
        double T, V;
        soa::energy(model, data, q, qd, T, V);
        sink = sink + T + V;
      }
      else
        throw nb::value_error(("unknown algorithm " + which).c_str());
      sink = sink + out[0] + Mq(0, 0) + W(0, 0) + Y(0, 0);
    }
    auto t1 = std::chrono::steady_clock::now();
    return std::chrono::duration<double, std::nano>(t1 - t0).count() / reps;
  }
};

}  // namespace

NB_MODULE(_soa, m) {
  m.doc() = "SOA dynamics core (C++17/Eigen). Use plant.Robot, not this module.";
  nb::class_<Core>(m, "Core")
      .def(nb::init<nb::dict, std::vector<std::string>>(), "description"_a,
           "link_names"_a = std::vector<std::string>())
      .def_ro("dof", &Core::n)
      .def("inverse_dynamics", &Core::inverse_dynamics, "q"_a, "qd"_a, "qdd"_a,
           "f_tip"_a = nb::none(), "out"_a = nb::none())
      .def("mass_solve", &Core::mass_solve, "q"_a, "b"_a, "mass_scale"_a,
           "out"_a = nb::none())
      .def("forward_dynamics", &Core::forward_dynamics, "q"_a, "qd"_a, "tau"_a,
           "f_tip"_a = nb::none(), "out"_a = nb::none())
      .def("bias_forces", &Core::bias_forces, "q"_a, "qd"_a, "out"_a = nb::none())
      .def("gravity_torques", &Core::gravity_torques, "q"_a, "out"_a = nb::none())
      .def("mass_matrix", &Core::mass_matrix, "q"_a, "out"_a = nb::none())
      .def("jacobian", &Core::jacobian, "q"_a, "out"_a = nb::none())
      .def("tip_twist", &Core::tip_twist, "q"_a, "qd"_a)
      .def("forward_kinematics", &Core::forward_kinematics, "q"_a)
      .def("tip_pose", &Core::tip_pose, "q"_a)
      .def("tip_positions", &Core::tip_positions, "q"_a)
      .def("mass_regressor", &Core::mass_regressor, "q"_a, "qd"_a, "qdd"_a,
           "out"_a = nb::none())
      .def("regressor", &Core::regressor, "q"_a, "qd"_a, "qdd"_a, "out"_a = nb::none())
      .def("energy", &Core::energy, "q"_a, "qd"_a)
      .def("inertial_parameters", &Core::inertial_parameters)
      .def("time_native", &Core::time_native, "which"_a, "reps"_a);
}
