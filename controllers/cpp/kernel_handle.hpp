// The Python-side owner of one native kernel (controllers/cpp/soacosim_kernel.h): shared by
// the kernels (controllers/cpp/kernels.cpp) and the engine (cosim/cpp/engine.cpp), both
// compiled into the extension module cosim.core._engine.
#pragma once

#include <nanobind/nanobind.h>

#include <string>
#include <utility>

#include "soacosim_kernel.h"

namespace soacosim __attribute__((visibility("hidden"))) {

struct Kernel {
  soacosim_kernel k{};   // the C interface the engine calls
  std::string kind;      // e.g. "pd_outer", "fmu2", "python", "user:libfoo.so"
  std::string block;     // the block's name, for a failure without a message ("" unknown)
  nanobind::object keep; // Python objects the kernel refers to (kept alive with it)

  Kernel() = default;
  Kernel(const Kernel&) = delete;
  Kernel& operator=(const Kernel&) = delete;
  ~Kernel() {
    if (k.destroy && k.self) k.destroy(k.self);
  }
};

// The message of a failed call (`call`: "reset", "outputs", "update"): the kernel's
// last_error, or -- when it gives none or an empty text, which must never reach the user as
// an empty message -- one naming the block, the kernel and the call. Both engines use it
// (Kernel.outputs & co. under the Python master, the native engine's failure report), so
// the two word it the same.
inline std::string failure_message(const Kernel& kr, const char* call) {
  const char* m = kr.k.last_error ? kr.k.last_error(kr.k.self) : nullptr;
  if (m != nullptr && *m != '\0') return m;
  return (kr.block.empty() ? std::string() : "block '" + kr.block + "': ") + "kernel '" +
         kr.kind + "' failed in " + call + "() and gave no message (" +
         (m == nullptr ? "last_error returned NULL" : "last_error returned an empty text") +
         ")";
}

// Whether `h` is a numpy array with flags.writeable False (construction and error paths).
inline bool read_only(nanobind::handle h) {
  return nanobind::hasattr(h, "flags") && nanobind::hasattr(h, "dtype") &&
         !nanobind::cast<bool>(h.attr("flags").attr("writeable"));
}

// Why an array the native code would write into in place is refused, worded alike by the
// kernels and the engine: a read-only numpy array is named as such, with what writes there
// (`writer`), rather than as a wrong type; anything else is told what it must be (`wanted`).
inline std::string not_writable(nanobind::handle h, const std::string& writer,
                                const std::string& wanted) {
  if (read_only(h))
    return "is a read-only numpy array (its flags.writeable is False) and " + writer +
           " in place: pass a writable array (e.g. a copy)";
  return "must be " + wanted + ", got " + std::string(nanobind::type_name(h.type()).c_str());
}

// Registers the Kernel type and the built-in controller kernels' factories on the module
// (kernels.cpp); the engine module calls it first.
void register_kernels(nanobind::module_& m);

}  // namespace soacosim
