// nanobind bindings: one C++ call per query, numpy in and out.
//
// Inputs are checked here (shape, finiteness) so a Python call costs one crossing;
// physical parameters are checked once, in plant/robot.py, when a model is built.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <string>

#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using InArr = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using OutArr = nb::ndarray<nb::numpy, double>;
using Map3r = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>;

std::string shape_str(const InArr& a) {
  std::string s = "(";
  for (size_t i = 0; i < a.ndim(); ++i) {
    s += std::to_string(a.shape(i));
    s += (a.ndim() == 1 || i + 1 < a.ndim()) ? "," : "";
    if (i + 1 < a.ndim()) s += " ";
  }
  return s + ")";
}

nb::object& asarray() {
  static nb::object fn = nb::module_::import_("numpy").attr("ascontiguousarray");
  return fn;
}

// A float64 C-contiguous view of `h`; converts lists and other dtypes once.
struct Arg {
  InArr arr;
  nb::object keep;
  const double* data() const { return arr.data(); }
};

Arg take(nb::handle h, const char* name) {
  Arg a;
  if (nb::try_cast(h, a.arr, false)) return a;
  try {
    a.keep = asarray()(h, "dtype"_a = "float64");
  } catch (nb::python_error& e) {
    throw nb::value_error((std::string(name) + ": not convertible to a float array").c_str());
  }
  if (!nb::try_cast(a.keep, a.arr, false))
    throw nb::value_error((std::string(name) + ": not convertible to a float array").c_str());
  return a;
}

void check_finite(const double* p, size_t count, const char* name) {
  for (size_t i = 0; i < count; ++i)
    if (!std::isfinite(p[i]))
      throw nb::value_error((std::string(name) + "[" + std::to_string(i) +
                             "] is not finite (" + std::to_string(p[i]) + ")")
                                .c_str());
}

// A vector argument of length n, checked.
Arg vec(nb::handle h, size_t n, const char* name) {
  Arg a = take(h, name);
  if (a.arr.ndim() != 1 || a.arr.shape(0) != n)
    throw nb::value_error((std::string(name) + " must have shape (" + std::to_string(n) +
                           ",), got " + shape_str(a.arr))
                              .c_str());
  check_finite(a.data(), n, name);
  return a;
}

// A fresh numpy array, or the caller's `out` array checked for shape and layout.
struct Out {
  double* ptr;
  nb::object obj;
};

Out make_out(nb::handle out, std::initializer_list<size_t> shape) {
  Out o;
  if (!out.is_none()) {
    nb::ndarray<double, nb::c_contig, nb::device::cpu> arr;
    if (!nb::try_cast(out, arr, false))
      throw nb::value_error("out must be a writable C-contiguous float64 numpy array");
    bool ok = arr.ndim() == shape.size();
    size_t i = 0;
    for (size_t s : shape) ok = ok && arr.shape(i++) == s;
    if (!ok) throw nb::value_error("out has the wrong shape");
    o.ptr = arr.data();
    o.obj = nb::borrow(out);
    return o;
  }
  size_t total = 1;
  for (size_t s : shape) total *= s;
  double* buf = new double[total];
  nb::capsule owner(buf, [](void* p) noexcept { delete[] static_cast<double*>(p); });
  o.ptr = buf;
  o.obj = nb::cast(OutArr(buf, shape.size(), shape.begin(), owner));
  return o;
}

using MapVec = Eigen::Map<const soa::VecX>;
using MapOut = Eigen::Map<soa::VecX>;
using MapMat = Eigen::Map<soa::MatX>;

class Core {
 public:
  soa::Model model;
  soa::Data data;
  size_t n;

  static soa::Model build(nb::dict d) {
    auto get = [&](const char* key, size_t count) -> InArr {
      if (!d.contains(key)) throw nb::value_error((std::string("missing field ") + key).c_str());
      InArr a = nb::cast<InArr>(d[key]);
      if (a.size() != count)
        throw nb::value_error((std::string("field ") + key + " has " +
                               std::to_string(a.size()) + " values, expected " +
                               std::to_string(count))
                                  .c_str());
      check_finite(a.data(), count, key);
      return a;
    };
    const int n = nb::cast<int>(d["dof"]);
    if (n < 1) throw nb::value_error("dof must be at least 1");
    soa::Model m;
    soa::resize(m, n);
    const size_t N = n;
    InArr type = get("type", N), Rj = get("R_joint", 9 * N), pj = get("p_joint", 3 * N),
          ax = get("axis", 3 * N), mass = get("mass", N), com = get("com", 3 * N),
          Ic = get("I_com", 9 * N), Rt = get("R_tip", 9), pt = get("p_tip", 3),
          g = get("gravity", 3), pm = get("payload_mass", 1), pc = get("payload_com", 3),
          pI = get("payload_I_com", 9), fv = get("viscous", N), fc = get("coulomb", N),
          arm = get("armature", N);
    for (int k = 0; k < n; ++k) {
      m.type[k] = type.data()[k] == 0.0 ? soa::kRevolute : soa::kPrismatic;
      m.R_joint[k] = Map3r(Rj.data() + 9 * k);
      m.p_joint[k] = Eigen::Map<const soa::Vec3>(pj.data() + 3 * k);
      m.axis[k] = Eigen::Map<const soa::Vec3>(ax.data() + 3 * k);
      m.mass[k] = mass.data()[k];
      m.com[k] = Eigen::Map<const soa::Vec3>(com.data() + 3 * k);
      m.I_com[k] = Map3r(Ic.data() + 9 * k);
      m.viscous[k] = fv.data()[k];
      m.coulomb[k] = fc.data()[k];
      m.armature[k] = arm.data()[k];
    }
    m.R_tip = Map3r(Rt.data());
    m.p_tip = Eigen::Map<const soa::Vec3>(pt.data());
    m.gravity = Eigen::Map<const soa::Vec3>(g.data());
    m.payload_mass = pm.data()[0];
    m.payload_com = Eigen::Map<const soa::Vec3>(pc.data());
    m.payload_I_com = Map3r(pI.data());
    soa::finalize(m);
    return m;
  }

  explicit Core(nb::dict d) : model(build(d)), data(model), n(model.n) {}

  const double* tip(nb::handle f_tip, Arg& keep) {
    if (f_tip.is_none()) return nullptr;
    keep = vec(f_tip, 6, "f_tip");
    return keep.data();
  }

  nb::object inverse_dynamics(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle f_tip,
                              nb::handle out) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd"), aa = vec(qdd, n, "qdd"), af;
    const double* f = tip(f_tip, af);
    Out o = make_out(out, {n});
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                          MapVec(aa.data(), n), f, MapOut(o.ptr, n));
    return o.obj;
  }

  nb::object forward_dynamics(nb::handle q, nb::handle qd, nb::handle tau, nb::handle f_tip,
                              nb::handle out) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd"), at = vec(tau, n, "tau"), af;
    const double* f = tip(f_tip, af);
    Out o = make_out(out, {n});
    soa::forward_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                          MapVec(at.data(), n), f, MapOut(o.ptr, n));
    return o.obj;
  }

  nb::object bias_forces(nb::handle q, nb::handle qd, nb::handle out) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd");
    Out o = make_out(out, {n});
    const soa::VecX zero = soa::VecX::Zero(n);
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), zero,
                          nullptr, MapOut(o.ptr, n));
    return o.obj;
  }

  nb::object gravity_torques(nb::handle q, nb::handle out) {
    Arg aq = vec(q, n, "q");
    Out o = make_out(out, {n});
    const soa::VecX zero = soa::VecX::Zero(n);
    soa::inverse_dynamics(model, data, MapVec(aq.data(), n), zero, zero, nullptr,
                          MapOut(o.ptr, n));
    return o.obj;
  }

  nb::object mass_matrix(nb::handle q, nb::handle out) {
    Arg aq = vec(q, n, "q");
    Out o = make_out(out, {n, n});
    soa::mass_matrix(model, data, MapVec(aq.data(), n), MapMat(o.ptr, n, n));
    return o.obj;
  }

  nb::object jacobian(nb::handle q, nb::handle out) {
    Arg aq = vec(q, n, "q");
    Out o = make_out(out, {6, n});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    soa::jacobian(model, data, MapMat(o.ptr, 6, n));
    return o.obj;
  }

  nb::object tip_twist(nb::handle q, nb::handle qd) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd");
    Out o = make_out(nb::none(), {6});
    soa::Vec6 Vt;
    soa::tip_twist(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), Vt);
    std::memcpy(o.ptr, Vt.data(), 6 * sizeof(double));
    return o.obj;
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
    Arg aq = vec(q, n, "q");
    Out o = make_out(nb::none(), {n + 1, 4, 4});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    for (size_t k = 0; k < n; ++k) pose(data.R[k], data.O[k], o.ptr + 16 * k);
    pose(data.R_tip, data.p_tip, o.ptr + 16 * n);
    return o.obj;
  }

  nb::object tip_pose(nb::handle q) {
    Arg aq = vec(q, n, "q");
    Out o = make_out(nb::none(), {4, 4});
    soa::kinematics(model, data, MapVec(aq.data(), n));
    pose(data.R_tip, data.p_tip, o.ptr);
    return o.obj;
  }

  size_t mass_columns() const { return n + (model.payload_mass > 0.0 ? 1 : 0); }

  nb::object mass_regressor(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle out) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd"), aa = vec(qdd, n, "qdd");
    const size_t c = mass_columns();
    Out o = make_out(out, {n, c});
    soa::mass_regressor(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                        MapVec(aa.data(), n), MapMat(o.ptr, n, c));
    return o.obj;
  }

  nb::object regressor(nb::handle q, nb::handle qd, nb::handle qdd, nb::handle out) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd"), aa = vec(qdd, n, "qdd");
    Out o = make_out(out, {n, 10 * n});
    soa::regressor(model, data, MapVec(aq.data(), n), MapVec(av.data(), n),
                   MapVec(aa.data(), n), MapMat(o.ptr, n, 10 * n));
    return o.obj;
  }

  std::pair<double, double> energy(nb::handle q, nb::handle qd) {
    Arg aq = vec(q, n, "q"), av = vec(qd, n, "qd");
    double T = 0.0, V = 0.0;
    soa::energy(model, data, MapVec(aq.data(), n), MapVec(av.data(), n), T, V);
    return {T, V};
  }

  nb::object inertial_parameters() {
    Out o = make_out(nb::none(), {10 * n});
    soa::inertial_parameters(model, MapOut(o.ptr, 10 * n));
    return o.obj;
  }

  // Native timing for bench/: median-free mean ns per call of one algorithm over
  // `reps` calls on fixed random-ish inputs, measured entirely in C++.
  double time_native(const std::string& which, int reps) {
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
      else if (which == "regressor")
        soa::regressor(model, data, q, qd, x, Y);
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
      .def(nb::init<nb::dict>(), "description"_a)
      .def_ro("dof", &Core::n)
      .def("inverse_dynamics", &Core::inverse_dynamics, "q"_a, "qd"_a, "qdd"_a,
           "f_tip"_a = nb::none(), "out"_a = nb::none())
      .def("forward_dynamics", &Core::forward_dynamics, "q"_a, "qd"_a, "tau"_a,
           "f_tip"_a = nb::none(), "out"_a = nb::none())
      .def("bias_forces", &Core::bias_forces, "q"_a, "qd"_a, "out"_a = nb::none())
      .def("gravity_torques", &Core::gravity_torques, "q"_a, "out"_a = nb::none())
      .def("mass_matrix", &Core::mass_matrix, "q"_a, "out"_a = nb::none())
      .def("jacobian", &Core::jacobian, "q"_a, "out"_a = nb::none())
      .def("tip_twist", &Core::tip_twist, "q"_a, "qd"_a)
      .def("forward_kinematics", &Core::forward_kinematics, "q"_a)
      .def("tip_pose", &Core::tip_pose, "q"_a)
      .def("mass_regressor", &Core::mass_regressor, "q"_a, "qd"_a, "qdd"_a,
           "out"_a = nb::none())
      .def("regressor", &Core::regressor, "q"_a, "qd"_a, "qdd"_a, "out"_a = nb::none())
      .def("energy", &Core::energy, "q"_a, "qd"_a)
      .def("inertial_parameters", &Core::inertial_parameters)
      .def("time_native", &Core::time_native, "which"_a, "reps"_a);
}
