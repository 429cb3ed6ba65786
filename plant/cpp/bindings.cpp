// nanobind bindings: one C++ call per query, numpy in and out.
//
// Inputs are checked here (shape, finiteness) so a Python call costs one crossing;
// physical parameters are checked once, in plant/robot.py, when a model is built.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/pair.h>
#include <nanobind/stl/string.h>

#include <chrono>
#include <cmath>
#include <cstring>
#include <string>

#include "soa.hpp"

namespace nb = nanobind;
using namespace nb::literals;

namespace {

using InArr = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using Map3r = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>;

// Leaked on purpose: a static nb::object would be released after the interpreter is gone.
nb::object& asarray() {
  static nb::object* fn = new nb::object(nb::module_::import_("numpy").attr("ascontiguousarray"));
  return *fn;
}

nb::object& np_empty() {
  static nb::object* fn = new nb::object(nb::module_::import_("numpy").attr("empty"));
  return *fn;
}

bool is_float64(const Py_buffer& v) {
  const char* f = v.format ? v.format : "B";
  if (f[0] == '<' || f[0] == '=' || f[0] == '@') ++f;
  return f[0] == 'd' && f[1] == '\0';
}

// numpy's public ABI (numpy/ndarraytypes.h, PyArrayObject_fields; the same layout in
// numpy 1.7 to 2.x). Reading these fields of an exact numpy.ndarray costs a few ns, where
// the buffer protocol costs ~45 ns per argument and ~170 ns on an array's first export
// (numpy builds and caches the export info), more than the 6-DOF dynamics themselves.
// The layout is verified once against the buffer protocol; if it does not match, every
// array goes through the buffer protocol instead.
struct NumpyHead {
  PyObject_HEAD
  char* data;
  int nd;
  Py_ssize_t* dimensions;
  Py_ssize_t* strides;
  PyObject* base;
  PyObject* descr;
  int flags;
};
constexpr int kCContiguous = 0x0001, kAligned = 0x0100, kWriteable = 0x0400;

struct NumpyAbi {
  PyTypeObject* ndarray = nullptr;
  PyObject* float64 = nullptr;  // the builtin float64 dtype (a singleton)
  bool ok = false;
};

const NumpyAbi& numpy_abi() {
  static const NumpyAbi abi = [] {
    NumpyAbi a;
    nb::module_ np = nb::module_::import_("numpy");
    nb::object arr = np.attr("empty")(nb::make_tuple(2, 3));
    a.ndarray = Py_TYPE(arr.ptr());
    Py_INCREF(a.ndarray);                             // kept for the process lifetime
    a.float64 = np.attr("dtype")("float64").release().ptr();
    const auto* h = reinterpret_cast<const NumpyHead*>(arr.ptr());
    Py_buffer v{};
    if (PyObject_GetBuffer(arr.ptr(), &v, PyBUF_RECORDS_RO) != 0) {
      PyErr_Clear();
      return a;
    }
    a.ok = v.buf == h->data && v.ndim == 2 && h->nd == 2 && h->dimensions[0] == 2 &&
           h->dimensions[1] == 3 && h->strides[0] == 24 && h->strides[1] == 8 &&
           h->descr == a.float64 && (h->flags & (kCContiguous | kAligned | kWriteable)) ==
                                        (kCContiguous | kAligned | kWriteable);
    PyBuffer_Release(&v);
    return a;
  }();
  return abi;
}

// The head of `obj` if it is an exact numpy.ndarray of the builtin float64 dtype,
// aligned, C-contiguous (and writable if asked), else null.
const NumpyHead* fast_array(PyObject* obj, bool writable) {
  const NumpyAbi& abi = numpy_abi();
  if (!abi.ok || Py_TYPE(obj) != abi.ndarray) return nullptr;
  const auto* h = reinterpret_cast<const NumpyHead*>(obj);
  const int need = kCContiguous | kAligned | (writable ? kWriteable : 0);
  if (h->descr != abi.float64 || (h->flags & need) != need) return nullptr;
  return h;
}

// A float64 C-contiguous view of an argument: numpy float64 arrays are read in place,
// other buffers through the buffer protocol; lists and other dtypes are converted once.
class Arg {
 public:
  Arg() = default;
  Arg(const Arg&) = delete;
  Arg& operator=(const Arg&) = delete;
  ~Arg() { release(); }

  void acquire(nb::handle h, const char* name) {
    release();
    if (const NumpyHead* a = fast_array(h.ptr(), false)) {
      set(a->data, a->nd, a->dimensions);
      return;
    }
    if (PyObject_GetBuffer(h.ptr(), &view_, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) == 0) {
      held_ = true;
      if (is_float64(view_)) {
        set(view_.buf, view_.ndim, view_.shape);
        return;
      }
      release();
    } else {
      PyErr_Clear();
    }
    try {
      keep_ = asarray()(h, "dtype"_a = "float64");
    } catch (nb::python_error&) {
      throw nb::value_error((std::string(name) + ": not convertible to a float array").c_str());
    }
    if (PyObject_GetBuffer(keep_.ptr(), &view_, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
      PyErr_Clear();
      throw nb::value_error((std::string(name) + ": not convertible to a float array").c_str());
    }
    held_ = true;
    set(view_.buf, view_.ndim, view_.shape);
  }

  const double* data() const { return data_; }
  int ndim() const { return ndim_; }
  size_t shape(int i) const { return static_cast<size_t>(shape_[i]); }
  std::string shape_str() const {
    std::string s = "(";
    for (int i = 0; i < ndim_; ++i) {
      s += std::to_string(shape_[i]);
      if (ndim_ == 1 || i + 1 < ndim_) s += ",";
      if (i + 1 < ndim_) s += " ";
    }
    return s + ")";
  }

 private:
  void set(void* data, int ndim, const Py_ssize_t* shape) {
    data_ = static_cast<const double*>(data);
    ndim_ = ndim;
    shape_ = shape;
  }
  void release() {
    if (held_) PyBuffer_Release(&view_);
    held_ = false;
  }
  const double* data_ = nullptr;
  int ndim_ = 0;
  const Py_ssize_t* shape_ = nullptr;
  Py_buffer view_{};
  bool held_ = false;
  nb::object keep_;
};

void check_finite(const double* p, size_t count, const char* name) {
  for (size_t i = 0; i < count; ++i)
    if (!std::isfinite(p[i]))
      throw nb::value_error((std::string(name) + "[" + std::to_string(i) +
                             "] is not finite (" + std::to_string(p[i]) + ")")
                                .c_str());
}

// A vector argument of length n, checked.
void vec(Arg& a, nb::handle h, size_t n, const char* name) {
  a.acquire(h, name);
  if (a.ndim() != 1 || a.shape(0) != n)
    throw nb::value_error((std::string(name) + " must have shape (" + std::to_string(n) +
                           ",), got " + a.shape_str())
                              .c_str());
  check_finite(a.data(), n, name);
}

// The result array: a fresh numpy.empty(shape), or the caller's `out` checked for
// shape, dtype, layout and writability. `shape` is a cached Python int or tuple.
class Out {
 public:
  Out(nb::handle out, const nb::object& shape, std::initializer_list<size_t> dims) {
    if (out.is_none()) {
      obj_ = np_empty()(shape);
      if (const NumpyHead* a = fast_array(obj_.ptr(), true)) {
        ptr = reinterpret_cast<double*>(a->data);
        return;
      }
    } else {
      obj_ = nb::borrow(out);
    }
    const int ndim = static_cast<int>(dims.size());
    const Py_ssize_t* shape_of = nullptr;
    int nd = 0;
    if (const NumpyHead* a = fast_array(obj_.ptr(), true)) {
      ptr = reinterpret_cast<double*>(a->data);
      nd = a->nd;
      shape_of = a->dimensions;
    } else {
      if (PyObject_GetBuffer(obj_.ptr(), &view_, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT |
                                                     PyBUF_WRITABLE) != 0) {
        PyErr_Clear();
        throw nb::value_error("out must be a writable C-contiguous float64 numpy array");
      }
      held_ = true;
      if (!is_float64(view_))
        throw nb::value_error("out must be a writable C-contiguous float64 numpy array");
      ptr = static_cast<double*>(view_.buf);
      nd = view_.ndim;
      shape_of = view_.shape;
    }
    bool ok = nd == ndim;
    int i = 0;
    for (size_t d : dims) ok = ok && static_cast<size_t>(shape_of[i++]) == d;
    if (!ok) throw nb::value_error("out has the wrong shape");
  }
  Out(const Out&) = delete;
  Out& operator=(const Out&) = delete;
  ~Out() {
    if (held_) PyBuffer_Release(&view_);
  }
  nb::object result() {
    if (held_) PyBuffer_Release(&view_);
    held_ = false;
    return std::move(obj_);
  }
  double* ptr = nullptr;

 private:
  Py_buffer view_{};
  bool held_ = false;
  nb::object obj_;
};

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

  explicit Core(nb::dict d)
      : model(build(d)),
        data(model),
        n(model.n),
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

  soa::VecX zero;  // qd = 0 / qdd = 0 without an allocation per call
  nb::object shape_n, shape_nn, shape_6n, shape_W, shape_Y, shape_fk, shape_44, shape_6,
      shape_10n;

  const double* tip(nb::handle f_tip, Arg& keep) {
    if (f_tip.is_none()) return nullptr;
    vec(keep, f_tip, 6, "f_tip");
    return keep.data();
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
      .def(nb::init<nb::dict>(), "description"_a)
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
      .def("mass_regressor", &Core::mass_regressor, "q"_a, "qd"_a, "qdd"_a,
           "out"_a = nb::none())
      .def("regressor", &Core::regressor, "q"_a, "qd"_a, "qdd"_a, "out"_a = nb::none())
      .def("energy", &Core::energy, "q"_a, "qd"_a)
      .def("inertial_parameters", &Core::inertial_parameters)
      .def("time_native", &Core::time_native, "which"_a, "reps"_a);
}
