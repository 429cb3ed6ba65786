// The native execution engine of cosim.Master: the same schedule, zero-order hold, multi-rate,
// log and stop rules as the Python master (cosim/core/master.py), with no Python per step
// unless a block has no native kernel (then that block is called back: a "mixed" run).
//
// cosim/core/native_engine.py compiles a Plan (cosim/core/plan.py) into an Engine: one signal
// buffer per output port (numpy arrays owned by Python; an FMU's ports are views of the FMU
// block's own output buffer, so fmi2GetReal writes where the Python block would), per
// schedule call the block and the ports mask, per block its update and period, the log row
// segments. `run(n)` then executes up to n steps into the preallocated numpy log, returning
// to Python between chunks (stop flag, LogSink flush, progress bar). Messages are composed in
// Python (cosim/core/run.py) from what run() reports, so both engines word them the same.
#include <Python.h>
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/tuple.h>
#include <nanobind/stl/vector.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>
#include <tuple>
#include <vector>

#include "kernel_handle.hpp"

namespace nb = nanobind;

namespace soacosim {
namespace {

using Vec = nb::ndarray<double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using Mat = nb::ndarray<double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;

// The current Python exception as an object (its traceback attached), the error cleared.
nb::object fetch_error() {
#if PY_VERSION_HEX >= 0x030C0000
  return nb::steal(PyErr_GetRaisedException());
#else
  PyObject *type = nullptr, *value = nullptr, *tb = nullptr;
  PyErr_Fetch(&type, &value, &tb);
  PyErr_NormalizeException(&type, &value, &tb);
  if (value != nullptr && tb != nullptr) PyException_SetTraceback(value, tb);
  Py_XDECREF(type);
  Py_XDECREF(tb);
  return nb::steal(value);
#endif
}

// ------------------------------------------------------------------------------ FMU kernel
// The FMU called through its FMI C API with the instance (component) and entry points of the
// FMUBlock's own fmpy slave: the same calls, value references and order as FMUBlock's
// partial_outputs/evaluator/update through its FMI adapter (cosim/core/fmu_block.py,
// cosim/core/fmi.py), so the results are bit-identical.
using fmi2SetReal_t = int (*)(void*, const unsigned int*, size_t, const double*);
using fmi2GetReal_t = int (*)(void*, const unsigned int*, size_t, double*);
using fmi2DoStep_t = int (*)(void*, double, double, int);
using fmi3SetFloat64_t = int (*)(void*, const uint32_t*, size_t, const double*, size_t);
using fmi3GetFloat64_t = int (*)(void*, const uint32_t*, size_t, double*, size_t);
using fmi3DoStep_t = int (*)(void*, double, double, bool, bool*, bool*, bool*, double*);

struct FmuCall {  // FMUBlock.native_call of one schedule call
  uint64_t mask;
  bool sets;     // the ports depend on inputs: set them first
  bool current;  // ... on all of them: update() need not set them again at this instant
  size_t vr_at, nvr, lo, nvalues;
};

struct FmuKernel {
  int fmi = 2;
  void* comp = nullptr;
  void* set = nullptr;
  void* get = nullptr;
  void* step = nullptr;
  double step_size = 0.0;
  std::string prefix;  // "block 'plant': "
  std::vector<std::vector<uint32_t>> in_vr;
  std::vector<size_t> in_width;
  std::vector<std::string> in_names;
  std::vector<uint32_t> out_vr;
  double* out_buf = nullptr;
  std::vector<FmuCall> calls;
  // FMUBlock's observable state (synced back after a run)
  double t = 0.0;
  bool has_inputs_at = false;
  double inputs_at = 0.0;
  bool failed = false;
  std::string error;
  bool flags[3] = {false, false, false};
  double last_time = 0.0;

  int fail(const std::string& call) {
    // FMUBlock._check(2, call): the status shown is always 2 there, so it is here.
    failed = true;
    char tbuf[64];
    std::snprintf(tbuf, sizeof tbuf, "%.6g", t);
    error = prefix + call + " failed with status 2 at t = " + tbuf + " s";
    return 1;
  }

  int set_inputs(const double* const* inputs) {
    for (size_t i = 0; i < in_vr.size(); ++i) {
      int status;
      if (fmi == 3)
        status = reinterpret_cast<fmi3SetFloat64_t>(set)(comp, in_vr[i].data(), in_vr[i].size(),
                                                         inputs[i], in_width[i]);
      else
        status = reinterpret_cast<fmi2SetReal_t>(set)(comp, in_vr[i].data(), in_vr[i].size(),
                                                      inputs[i]);
      if (status > 1) return fail((fmi == 3 ? "fmi3SetFloat64(" : "fmi2SetReal(") +
                                  in_names[i] + ")");
    }
    return 0;
  }

  static int reset(void*, double) { return 0; }  // FMUBlock.reset ran before the engine

  static int outputs(void* self, double t, const double* const* inputs, double* const*,
                     uint64_t ports) {
    auto* f = static_cast<FmuKernel*>(self);
    f->t = t;
    const FmuCall* c = nullptr;
    for (const auto& call : f->calls)
      if (call.mask == ports) c = &call;
    if (c == nullptr) {
      f->error = f->prefix + "no FMU call plan for this set of ports";
      return 1;
    }
    if (c->sets) {
      if (f->set_inputs(inputs)) return 1;
      if (c->current) {
        f->has_inputs_at = true;
        f->inputs_at = t;
      }
    }
    // One contiguous range of the FMU's output buffer (ports in between included, as in
    // FMUBlock): the engine's signal buffers of this block are views of that buffer.
    if (f->fmi == 3) {
      if (reinterpret_cast<fmi3GetFloat64_t>(f->get)(f->comp, f->out_vr.data() + c->vr_at,
                                                     c->nvr, f->out_buf + c->lo,
                                                     c->nvalues) > 1)
        return f->fail("fmi3GetFloat64");
    } else if (reinterpret_cast<fmi2GetReal_t>(f->get)(f->comp, f->out_vr.data() + c->vr_at,
                                                       c->nvr, f->out_buf + c->lo) > 1) {
      return f->fail("fmi2GetReal");
    }
    return 0;
  }

  static int update(void* self, double t, const double* const* inputs) {
    auto* f = static_cast<FmuKernel*>(self);
    f->t = t;
    if (!(f->has_inputs_at && f->inputs_at == t)) {  // not yet sent at this instant
      if (f->set_inputs(inputs)) return 1;
    }
    f->has_inputs_at = false;
    if (f->fmi == 3) {
      if (reinterpret_cast<fmi3DoStep_t>(f->step)(f->comp, t, f->step_size, true, &f->flags[0],
                                                  &f->flags[1], &f->flags[2],
                                                  &f->last_time) > 1)
        return f->fail("fmi3DoStep");
    } else if (reinterpret_cast<fmi2DoStep_t>(f->step)(f->comp, t, f->step_size, 1) > 1) {
      return f->fail("fmi2DoStep");
    }
    return 0;
  }

  static const char* last_error(void* self) { return static_cast<FmuKernel*>(self)->error.c_str(); }
  static void destroy(void* self) { delete static_cast<FmuKernel*>(self); }
};

nb::object make_fmu_kernel(int fmi, const std::string& prefix, uintptr_t comp, uintptr_t set,
                           uintptr_t get, uintptr_t step, double step_size,
                           const std::vector<std::vector<uint32_t>>& in_vr,
                           const std::vector<size_t>& in_width,
                           const std::vector<std::string>& in_names,
                           const std::vector<uint32_t>& out_vr, uintptr_t out_buf,
                           const std::vector<std::tuple<uint64_t, bool, bool, size_t, size_t,
                                                        size_t, size_t>>& calls,
                           nb::object keep) {
  if (fmi != 2 && fmi != 3) throw nb::value_error("fmu kernel: fmi must be 2 or 3");
  if (!comp || !set || !get || !step || !out_buf)
    throw nb::value_error("fmu kernel: null instance, entry point or buffer");
  if (in_vr.size() != in_width.size() || in_vr.size() != in_names.size())
    throw nb::value_error("fmu kernel: inputs, widths and names differ in length");
  auto f = std::make_unique<FmuKernel>();
  f->fmi = fmi;
  f->comp = reinterpret_cast<void*>(comp);
  f->set = reinterpret_cast<void*>(set);
  f->get = reinterpret_cast<void*>(get);
  f->step = reinterpret_cast<void*>(step);
  f->step_size = step_size;
  f->prefix = prefix;
  f->in_vr = in_vr;
  f->in_width = in_width;
  f->in_names = in_names;
  f->out_vr = out_vr;
  f->out_buf = reinterpret_cast<double*>(out_buf);
  for (const auto& [mask, sets, current, vr_at, nvr, lo, nvalues] : calls) {
    if (vr_at + nvr > out_vr.size())
      throw nb::value_error("fmu kernel: a call's value references are out of range");
    f->calls.push_back({mask, sets, current, vr_at, nvr, lo, nvalues});
  }
  auto* kernel = new Kernel();
  kernel->k.abi = SOACOSIM_KERNEL_ABI;
  kernel->k.self = f.release();
  kernel->k.reset = &FmuKernel::reset;
  kernel->k.outputs = &FmuKernel::outputs;
  kernel->k.update = &FmuKernel::update;
  kernel->k.last_error = &FmuKernel::last_error;
  kernel->k.destroy = &FmuKernel::destroy;
  kernel->kind = fmi == 3 ? "fmu3" : "fmu2";
  kernel->keep = std::move(keep);
  return nb::cast(kernel, nb::rv_policy::take_ownership);
}

// (t, inputs_at or None, failed) of an FMU kernel: FMUBlock's state after a native run.
nb::tuple fmu_state(Kernel& kernel) {
  if (kernel.kind != "fmu2" && kernel.kind != "fmu3")
    throw nb::type_error("fmu_state: not an FMU kernel");
  auto* f = static_cast<FmuKernel*>(kernel.k.self);
  nb::object at = f->has_inputs_at ? nb::object(nb::float_(f->inputs_at)) : nb::none();
  return nb::make_tuple(f->t, at, f->failed);
}

// An array the engine writes into (a signal buffer, the log, its scratch row), checked with
// a message that says what is wrong: a read-only array by name (nanobind's own refusal only
// lists the accepted signatures). Construction only.
template <typename Array, int Dims>
Array writable(nb::handle h, const std::string& what) {
  if (!soacosim::read_only(h)) {
    try {
      return nb::cast<Array>(h, false);  // no conversion: a copy would not be written back
    } catch (const nb::cast_error&) {
    }
  }
  throw nb::value_error(
      (what + " " + soacosim::not_writable(h, "the engine writes into it",
                                           "a C-contiguous float64 numpy array of " +
                                               std::to_string(Dims) + " dimension(s)"))
          .c_str());
}

// ------------------------------------------------------------------------------ the engine
enum Status : int { CHUNK = 0, FULL = 1, DONE = 2, NONFINITE = 3, FAILED = 4, STOPPED = 5 };
enum Phase : int { PH_SIGNAL = -1, PH_OUTPUTS = 0, PH_ON_STEP = 1, PH_UPDATE = 2 };

struct PyBlock {  // a block with no native kernel, called back (native_engine.py builds it)
  nb::object name;      // block name (str)
  nb::object inputs;    // its inputs mapping: numpy views of the drivers' signal buffers
  nb::object update;    // bound update method, or None (its body is empty)
  nb::object as_output; // native_engine._as_output(block, port, array, width)
  std::vector<nb::object> port_names;
  std::vector<size_t> widths;
  std::vector<double*> sig;           // the engine's buffer of each output port
  std::vector<nb::object> ref;        // the arrays the Python master would pass on
  std::vector<const double*> ref_ptr; // their data (null: not bound yet)

  // The signals are the bound arrays (as in the Python master, where consumers read the
  // block's own output arrays): copy them into the engine's buffers after every callback,
  // so an array the block changes in place (in outputs or update) is seen as it would be.
  void sync() {
    for (size_t p = 0; p < ref_ptr.size(); ++p)
      if (ref_ptr[p] != nullptr) std::memcpy(sig[p], ref_ptr[p], widths[p] * sizeof(double));
  }
};

struct KBlock {  // a native kernel with its input and output pointer tables
  soacosim_kernel* k = nullptr;
  const Kernel* kernel = nullptr;  // its owner (kind and block name for messages)
  nb::object owner;  // the Kernel object
  std::vector<const double*> in;
  std::vector<double*> out;
};

struct CallRec {
  int block;
  int period;
  uint64_t mask = 0;     // native: the ports to compute
  nb::object fn;         // python: the evaluate(t, inputs) callable
  std::vector<int> ports;  // python: the output ports this call settles
};

struct UpdateRec {
  int block;
  int period;
};

class Engine {
 public:
  Engine(double t0, double step, int64_t n_steps, int64_t log_every)
      : t0_(t0), h_(step), n_steps_(n_steps), every_(log_every) {
    if (!(step > 0.0)) throw nb::value_error("Engine: step must be > 0");
    if (n_steps < 1 || log_every < 1) throw nb::value_error("Engine: n_steps, log_every >= 1");
  }

  int add_signal(nb::handle array, nb::object owner, const std::string& name) {
    Vec arr = writable<Vec, 1>(array, "signal " + (name.empty() ? std::string("buffer") : name));
    sig_.push_back(arr.data());
    sig_width_.push_back(arr.shape(0));
    keep_.push_back(std::move(owner));
    return int(sig_.size()) - 1;
  }

  int add_kernel_block(nb::object kernel, const std::vector<int>& inputs,
                       const std::vector<int>& outputs) {
    Kernel& kr = nb::cast<Kernel&>(kernel);
    if (kr.k.abi != SOACOSIM_KERNEL_ABI)
      throw nb::value_error("kernel ABI version mismatch");
    if (kr.k.outputs == nullptr) throw nb::value_error("kernel without outputs()");
    KBlock b;
    b.k = &kr.k;
    b.kernel = &kr;
    b.owner = kernel;
    for (int s : inputs) b.in.push_back(sig_.at(size_t(s)));
    for (int s : outputs) b.out.push_back(sig_.at(size_t(s)));
    kblocks_.push_back(std::move(b));
    kinds_.push_back(0);
    index_.push_back(int(kblocks_.size()) - 1);
    return int(kinds_.size()) - 1;
  }

  int add_python_block(nb::object name, nb::object inputs, nb::object update,
                       nb::object as_output, const std::vector<nb::object>& port_names,
                       const std::vector<int>& outputs) {
    PyBlock b;
    b.name = name;
    b.inputs = inputs;
    b.update = update;
    b.as_output = as_output;
    b.port_names = port_names;
    for (int s : outputs) {
      b.sig.push_back(sig_.at(size_t(s)));
      b.widths.push_back(sig_width_.at(size_t(s)));
    }
    if (b.port_names.size() != b.sig.size())
      throw nb::value_error("python block: port names and outputs differ in length");
    b.ref.resize(b.sig.size());
    b.ref_ptr.assign(b.sig.size(), nullptr);
    pyblocks_.push_back(std::move(b));
    kinds_.push_back(1);
    index_.push_back(int(pyblocks_.size()) - 1);
    has_python_ = true;
    return int(kinds_.size()) - 1;
  }

  void add_call(int block, int period, uint64_t mask, nb::object fn,
                const std::vector<int>& ports) {
    check_block(block);
    if (period < 1) throw nb::value_error("add_call: period must be >= 1");
    CallRec c{block, period, mask, fn, ports};
    calls_.push_back(std::move(c));
  }

  void add_update(int block, int period) {
    check_block(block);
    if (period < 1) throw nb::value_error("add_update: period must be >= 1");
    if (kinds_[size_t(block)] == 0 && kblocks_[size_t(index_[size_t(block)])].k->update == nullptr)
      return;  // no state: nothing to call
    updates_.push_back({block, period});
  }

  void set_log(nb::handle log_array, nb::handle scratch_array, const std::vector<int>& logged) {
    Mat log = writable<Mat, 2>(log_array, "the log buffer");
    Vec scratch = writable<Vec, 1>(scratch_array, "the log's scratch row");
    keep_.push_back(nb::borrow(log_array));
    keep_.push_back(nb::borrow(scratch_array));
    log_ = log.data();
    log_rows_ = int64_t(log.shape(0));
    width_ = log.shape(1);
    scratch_ = scratch.data();
    if (scratch.shape(0) != width_) throw nb::value_error("set_log: scratch width");
    segs_.clear();
    size_t total = 0;
    for (int s : logged) {
      const double* p = sig_.at(size_t(s));
      size_t w = sig_width_[size_t(s)];
      // Ports back to back in one buffer (an FMU's outputs) are copied as one piece.
      if (!segs_.empty() && segs_.back().first + segs_.back().second == p)
        segs_.back().second += w;
      else
        segs_.emplace_back(p, w);
      total += w;
    }
    if (total != width_) throw nb::value_error("set_log: logged widths differ from the log's");
    full_ = log_rows_ + 1;  // never, without a sink
  }

  void set_sink_rows(int64_t full) { full_ = full; }
  void set_stop(nb::object stop) {
    stop_ = stop;
    // The attribute name once per run, interned (the stop flag is read before every step
    // of a mixed run, as the Python master reads stop.signum).
    if (!signum_name_.is_valid()) signum_name_ = nb::steal(PyUnicode_InternFromString("signum"));
  }
  void set_on_step(nb::object fn) {
    on_step_ = fn;
    has_python_ = true;
  }

  // The native kernels' reset(t0): None, or the failure message of block `block`.
  nb::object reset_kernel(int block, double t0) {
    check_block(block);
    if (kinds_[size_t(block)] != 0) return nb::none();
    const KBlock& b = kblocks_[size_t(index_[size_t(block)])];
    if (b.k->reset == nullptr || b.k->reset(b.k->self, t0) == 0) return nb::none();
    return nb::str(failure_message(*b.kernel, "reset").c_str());
  }

  int run(int64_t max_steps) {
    if (log_ == nullptr) throw nb::value_error("run: set_log first");
    if (k_ > n_steps_) return DONE;
    if (has_python_) return loop(max_steps);
    nb::gil_scoped_release release;  // nothing in the plan calls Python (FMU loggers
    return loop(max_steps);          // take the GIL themselves)
  }

  // The current signal values into log row `row` (a block failed mid-instant).
  void capture_row(int64_t row) {
    if (row < 0 || row >= log_rows_) throw nb::index_error("capture_row: row out of range");
    write_row(log_ + size_t(row) * width_);
  }

  int64_t k() const { return k_; }
  int64_t n_logged() const { return n_logged_; }
  void set_n_logged(int64_t n) { n_logged_ = n; }
  bool mixed() const { return has_python_; }
  // (step, phase, block, message, exception or None); the exception is handed over (its
  // traceback reaches the caller's frame, which holds this engine: no cycle kept here).
  nb::tuple failure() {
    nb::object exc = fail_exc_.is_valid() ? fail_exc_ : nb::none();
    fail_exc_ = nb::object();
    return nb::make_tuple(fail_k_, fail_phase_, fail_block_, fail_msg_, exc);
  }

  // Drop every Python object the plan holds (blocks, callables, buffers, kernels): the
  // engine is not garbage-collected, so references back to it would otherwise never go.
  void close() {
    pyblocks_.clear();
    kblocks_.clear();
    calls_.clear();
    updates_.clear();
    kinds_.clear();
    index_.clear();
    segs_.clear();
    sig_.clear();
    sig_width_.clear();
    keep_.clear();
    stop_ = nb::object();
    on_step_ = nb::object();
    fail_exc_ = nb::object();
    log_ = nullptr;
    scratch_ = nullptr;
  }

 private:
  void check_block(int block) const {
    if (block < 0 || size_t(block) >= kinds_.size()) throw nb::index_error("no such block");
  }

  void write_row(double* row) const {
    for (const auto& [p, w] : segs_) {
      std::memcpy(row, p, w * sizeof(double));
      row += w;
    }
  }

  int fail_native(int64_t k, int phase, int block, const KBlock& b) {
    fail_k_ = k;
    fail_phase_ = phase;
    fail_block_ = block;
    fail_msg_ = failure_message(*b.kernel, phase == PH_UPDATE ? "update" : "outputs");
    fail_exc_ = nb::object();
    return FAILED;
  }

  int fail_python(int64_t k, int phase, int block) {  // the Python error indicator is set
    fail_k_ = k;
    fail_phase_ = phase;
    fail_block_ = block;
    fail_msg_.clear();
    fail_exc_ = fetch_error();
    return FAILED;
  }

  // One Python outputs call, with the Python master's binding rules (cosim/core/master.py,
  // _Call.evaluate): a port's first call binds the returned array (the signal consumers
  // read); at every later call an array that is not the bound one is copied into it. The
  // identity is checked at every call, as the Python master does, so a block that switches
  // to fresh arrays at any time (not only in its first hits) is followed.
  bool py_call(CallRec& c, PyBlock& b, double t) {
    PyObject* args[2] = {nullptr, b.inputs.ptr()};
    PyObject* tt = PyFloat_FromDouble(t);
    if (tt == nullptr) return false;
    args[0] = tt;
    PyObject* outs = PyObject_Vectorcall(c.fn.ptr(), args, 2, nullptr);
    Py_DECREF(tt);
    if (outs == nullptr) return false;
    bool ok = true;
    for (int p : c.ports) {
      PyObject* arr = PyObject_GetItem(outs, b.port_names[size_t(p)].ptr());
      if (arr == nullptr) { ok = false; break; }
      if (b.ref_ptr[size_t(p)] == nullptr) {
        PyObject* bargs[4] = {b.name.ptr(), b.port_names[size_t(p)].ptr(), arr, nullptr};
        PyObject* w = PyLong_FromSize_t(b.widths[size_t(p)]);
        bargs[3] = w;
        PyObject* bound = w ? PyObject_Vectorcall(b.as_output.ptr(), bargs, 4, nullptr)
                            : nullptr;
        Py_XDECREF(w);
        Py_DECREF(arr);
        if (bound == nullptr) { ok = false; break; }
        nb::object ref = nb::steal(bound);
        Vec v;
        try {
          v = nb::cast<Vec>(ref, false);
        } catch (const std::exception&) {
          PyErr_SetString(PyExc_TypeError, "engine: output array is not float64");
          ok = false;
          break;
        }
        b.ref_ptr[size_t(p)] = v.data();
        b.ref[size_t(p)] = ref;
      } else {
        const bool same = arr == b.ref[size_t(p)].ptr();
        const bool done = same || copyto(b.ref[size_t(p)].ptr(), arr);
        Py_DECREF(arr);
        if (!done) { ok = false; break; }
      }
    }
    Py_DECREF(outs);
    b.sync();
    return ok;
  }

  bool copyto(PyObject* dst, PyObject* src) {
    if (!copyto_.is_valid()) copyto_ = nb::module_::import_("numpy").attr("copyto");
    PyObject* args[2] = {dst, src};
    PyObject* r = PyObject_Vectorcall(copyto_.ptr(), args, 2, nullptr);
    if (r == nullptr) return false;
    Py_DECREF(r);
    return true;
  }

  bool py_update(PyBlock& b, double t) {
    PyObject* tt = PyFloat_FromDouble(t);
    if (tt == nullptr) return false;
    PyObject* args[2] = {tt, b.inputs.ptr()};
    PyObject* r = PyObject_Vectorcall(b.update.ptr(), args, 2, nullptr);
    Py_DECREF(tt);
    if (r == nullptr) return false;
    Py_DECREF(r);
    b.sync();
    return true;
  }

  // steps k_, k_+1, ... : outputs in schedule order, the log row and its finiteness, then
  // the updates of the blocks with a sample hit (Master._run, one iteration per step).
  int loop(int64_t max_steps) {
    const int64_t end = k_ + max_steps;
    while (k_ < end) {
      const int64_t k = k_;
      if (has_python_) {  // the Python master looks at the stop flag before every step
        if (PyErr_CheckSignals() != 0) return fail_python(k, PH_SIGNAL, -1);
        if (stop_.is_valid() && stop_signum() != 0) return STOPPED;
      }
      const double t = t0_ + double(k) * h_;
      for (auto& c : calls_) {
        if (c.period != 1 && k % c.period) continue;
        const size_t bi = size_t(c.block);
        if (kinds_[bi] == 0) {
          KBlock& b = kblocks_[size_t(index_[bi])];
          if (b.k->outputs(b.k->self, t, b.in.data(), b.out.data(), c.mask) != 0)
            return fail_native(k, PH_OUTPUTS, c.block, b);
        } else if (!py_call(c, pyblocks_[size_t(index_[bi])], t)) {
          return fail_python(k, PH_OUTPUTS, c.block);
        }
      }
      const bool logged = k % every_ == 0;
      double* row = logged ? log_ + size_t(n_logged_) * width_ : scratch_;
      write_row(row);
      bool finite = true;
      for (size_t i = 0; i < width_; ++i) finite &= std::isfinite(row[i]);
      if (!finite) {
        if (!logged)  // keep the failing instant in the partial log
          std::memcpy(log_ + size_t(n_logged_) * width_, row, width_ * sizeof(double));
        fail_k_ = k;
        fail_row_ = n_logged_;
        ++n_logged_;
        k_ = k;
        return NONFINITE;
      }
      if (logged) ++n_logged_;
      if (on_step_.is_valid()) {
        PyObject* kk = PyLong_FromLongLong(k);
        PyObject* tt = PyFloat_FromDouble(t);
        PyObject* args[2] = {kk, tt};
        PyObject* r = (kk && tt) ? PyObject_Vectorcall(on_step_.ptr(), args, 2, nullptr)
                                 : nullptr;
        Py_XDECREF(kk);
        Py_XDECREF(tt);
        if (r == nullptr) return fail_python(k, PH_ON_STEP, -1);
        Py_DECREF(r);
      }
      if (k == n_steps_) {
        k_ = k + 1;
        return DONE;
      }
      for (const auto& u : updates_) {
        if (u.period != 1 && k % u.period) continue;
        const size_t bi = size_t(u.block);
        if (kinds_[bi] == 0) {
          KBlock& b = kblocks_[size_t(index_[bi])];
          if (b.k->update(b.k->self, t, b.in.data()) != 0)
            return fail_native(k, PH_UPDATE, u.block, b);
        } else if (!py_update(pyblocks_[size_t(index_[bi])], t)) {
          return fail_python(k, PH_UPDATE, u.block);
        }
      }
      k_ = k + 1;
      if (logged && n_logged_ == full_) return FULL;
    }
    return CHUNK;
  }

  long stop_signum() {
    PyObject* v = PyObject_GetAttr(stop_.ptr(), signum_name_.ptr());
    if (v == nullptr) {
      PyErr_Clear();
      return 0;
    }
    long s = PyLong_AsLong(v);
    Py_DECREF(v);
    if (s == -1 && PyErr_Occurred()) PyErr_Clear();
    return s;
  }

  double t0_, h_;
  int64_t n_steps_, every_;
  std::vector<double*> sig_;
  std::vector<size_t> sig_width_;
  std::vector<nb::object> keep_;
  std::vector<int> kinds_;  // per block: 0 native kernel, 1 Python callback
  std::vector<int> index_;  // into kblocks_ / pyblocks_
  std::vector<KBlock> kblocks_;
  std::vector<PyBlock> pyblocks_;
  std::vector<CallRec> calls_;
  std::vector<UpdateRec> updates_;
  std::vector<std::pair<const double*, size_t>> segs_;
  double* log_ = nullptr;
  double* scratch_ = nullptr;
  int64_t log_rows_ = 0;
  size_t width_ = 0;
  int64_t full_ = 0;
  bool has_python_ = false;
  nb::object stop_, on_step_, copyto_, signum_name_;
  int64_t k_ = 0, n_logged_ = 0;
  int64_t fail_k_ = -1, fail_row_ = -1;
  int fail_phase_ = 0, fail_block_ = -1;
  std::string fail_msg_;
  nb::object fail_exc_;
};

}  // namespace

}  // namespace soacosim

NB_MODULE(_engine, m) {
  using namespace soacosim;
  m.doc() = "soacosim native engine and block kernels";
  register_kernels(m);  // first: the Kernel type
  m.attr("KERNEL_ABI") = SOACOSIM_KERNEL_ABI;
  m.attr("CHUNK") = int(CHUNK);
  m.attr("FULL") = int(FULL);
  m.attr("DONE") = int(DONE);
  m.attr("NONFINITE") = int(NONFINITE);
  m.attr("FAILED") = int(FAILED);
  m.attr("STOPPED") = int(STOPPED);
  m.def("kernel_abi", [](Kernel& k) { return k.k.abi; }, "The ABI version a kernel declares.");
  m.def("kernel_kind", [](Kernel& k) { return k.kind; }, "A kernel's kind, e.g. \"fmu2\".");
  m.def("fmu_kernel", &make_fmu_kernel, nb::arg("fmi"), nb::arg("prefix"),
        nb::arg("component"), nb::arg("set"), nb::arg("get"), nb::arg("step"),
        nb::arg("step_size"), nb::arg("in_vr"), nb::arg("in_width"), nb::arg("in_names"),
        nb::arg("out_vr"), nb::arg("out_buf"), nb::arg("calls"), nb::arg("keep"),
        "A Kernel calling an instantiated FMU's fmi2/fmi3 entry points (FMUBlock.native_plan).");
  m.def("fmu_state", &fmu_state, "(t, inputs_at or None, failed) of an FMU kernel.");
  nb::class_<Engine>(m, "Engine")
      .def(nb::init<double, double, int64_t, int64_t>(), nb::arg("t0"), nb::arg("step"),
           nb::arg("n_steps"), nb::arg("log_every"))
      // arrays are taken as they are (writable, no conversion): a converted copy would leave
      // the engine pointing at a temporary
      .def("add_signal", &Engine::add_signal, nb::arg("array"), nb::arg("owner"),
           nb::arg("name") = "")
      .def("add_kernel_block", &Engine::add_kernel_block)
      .def("add_python_block", &Engine::add_python_block, nb::arg("name"), nb::arg("inputs"),
           nb::arg("update").none(), nb::arg("as_output"), nb::arg("port_names"),
           nb::arg("outputs"))
      .def("add_call", &Engine::add_call, nb::arg("block"), nb::arg("period"),
           nb::arg("mask"), nb::arg("fn").none(), nb::arg("ports"))
      .def("add_update", &Engine::add_update)
      .def("set_log", &Engine::set_log, nb::arg("log"), nb::arg("scratch"), nb::arg("logged"))
      .def("set_sink_rows", &Engine::set_sink_rows)
      .def("set_stop", &Engine::set_stop)
      .def("set_on_step", &Engine::set_on_step)
      .def("reset_kernel", &Engine::reset_kernel)
      .def("run", &Engine::run, nb::arg("max_steps"))
      .def("capture_row", &Engine::capture_row)
      .def_prop_ro("k", &Engine::k)
      .def_prop_ro("mixed", &Engine::mixed)
      .def_prop_rw("n_logged", &Engine::n_logged, &Engine::set_n_logged)
      .def("failure", &Engine::failure)
      .def("close", &Engine::close);
}
