// nanobind support shared by the extension modules: fast float64 numpy arguments and
// results, and a soa::Model from a Robot description. Header-only, included by
// plant/cpp/bindings.cpp and controllers/cpp/adaptive_native.cpp.
#pragma once

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cmath>
#include <string>

#include "soa.hpp"

// Hidden like nanobind's own types, which these classes hold.
namespace soa_nb __attribute__((visibility("hidden"))) {

namespace nb = nanobind;
using namespace nb::literals;


using InArr = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using Map3r = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>;

// Leaked on purpose: a static nb::object would be released after the interpreter is gone.
inline nb::object& asarray() {
  static nb::object* fn = new nb::object(nb::module_::import_("numpy").attr("ascontiguousarray"));
  return *fn;
}

inline nb::object& np_empty() {
  static nb::object* fn = new nb::object(nb::module_::import_("numpy").attr("empty"));
  return *fn;
}

inline bool is_float64(const Py_buffer& v) {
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

inline const NumpyAbi& numpy_abi() {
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
inline const NumpyHead* fast_array(PyObject* obj, bool writable) {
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

inline void check_finite(const double* p, size_t count, const char* name) {
  for (size_t i = 0; i < count; ++i)
    if (!std::isfinite(p[i]))
      throw nb::value_error((std::string(name) + "[" + std::to_string(i) +
                             "] is not finite (" + std::to_string(p[i]) + ")")
                                .c_str());
}

// A vector argument of length n, checked.
inline void vec(Arg& a, nb::handle h, size_t n, const char* name) {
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

// A soa::Model from Robot.description() (flat float arrays; plant/robot.py checks the
// physics, this checks sizes and finiteness).
inline soa::Model model_from_description(nb::dict d) {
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

}  // namespace soa_nb
