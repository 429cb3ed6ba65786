// The FMI 3.0 layer (co-simulation and model exchange) over the same robot model as the
// FMI 2.0 layer (fmi2.cpp): call-sequence masks, argument checks, logging; the model is
// in model.cpp. Every entry point catches everything: no exception crosses the C ABI.
// Only the fmi3* symbols are exported (fmi3Functions.h marks them visible, the rest is
// hidden by -fvisibility=hidden and the version script exports.map).
//
// Variables: an FMI 3.0 variable is a run of consecutive elements of one group of the
// variable table (fmu/variables.py, fmu/description3.py): its value reference is the
// FMI 2.0 value reference of its first element, and it holds
//   - the whole group when the name template ends in "[{k}]" (tau, q, q0, ...: [n]),
//   - one component row when it ends in "[{j}]" (link[2].com, gravity, quat_tip: [width]),
//   - one view of a split group (moment_tip, force_tip, omega_tip, velocity_tip: [3]),
//   - one element otherwise (link[2].mass, link[2].Ixx, h_internal).
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>

#include "fmi3Functions.h"
#include "model.hpp"

namespace {

using soafmu::Robot;
using soafmu::State;
using soafmu::Status;

#ifdef _WIN32
constexpr bool kWindowsPaths = true;
#else
constexpr bool kWindowsPaths = false;
#endif

// Value references outside the groups (fmu/description3.py: TIME_VR, DOF_VR).
constexpr fmi3ValueReference kTimeVr = 1000000000u;
constexpr fmi3ValueReference kDofVr = 1000000001u;

// Model states of FMI 3.0 (section 3.2, figure "state machine"), one bit each.
enum Phase : unsigned {
  kInstantiated = 1u << 0,
  kInitialization = 1u << 1,
  kStepMode = 1u << 2,        // CS
  kEventMode = 1u << 3,       // ME, and CS with eventModeUsed
  kContinuousTime = 1u << 4,  // ME
  kTerminated = 1u << 5,
  kError = 1u << 6,
};
constexpr unsigned kAnyAlive = kInstantiated | kInitialization | kStepMode | kEventMode |
                               kContinuousTime | kTerminated | kError;
constexpr unsigned kAfterInit =
    kInitialization | kStepMode | kEventMode | kContinuousTime | kTerminated | kError;
constexpr unsigned kSettable =
    kInstantiated | kInitialization | kStepMode | kEventMode | kContinuousTime;

const char* phase_name(unsigned p) {
  switch (p) {
    case kInstantiated: return "Instantiated";
    case kInitialization: return "Initialization Mode";
    case kStepMode: return "Step Mode";
    case kEventMode: return "Event Mode";
    case kContinuousTime: return "Continuous-Time Mode";
    case kTerminated: return "Terminated";
    case kError: return "error";
  }
  return "?";
}

// The log categories of modelDescription.xml <LogCategories> (as the FMI 2.0 FMU).
enum Category : unsigned {
  kCatWarning = 1u << 0,  // logStatusWarning
  kCatDiscard = 1u << 1,  // logStatusDiscard
  kCatError = 1u << 2,    // logStatusError
  kCatLimits = 1u << 3,   // logLimits: limit excursions under range_policy = 1 (log)
  kCatAll = 1u << 4,      // logAll: everything else (debug)
};
constexpr int kNumCategories = 5;
constexpr unsigned kAllCategories = (1u << kNumCategories) - 1;
const char* const kCategoryNames[kNumCategories] = {
    "logStatusWarning", "logStatusDiscard", "logStatusError", "logLimits", "logAll"};

enum Kind { kModelExchange, kCoSimulation };

// Largest number of scalar elements one derivative call can name (all outputs, all
// inputs and states, each once).
constexpr int kMaxElements = 8 * soafmu::kMaxDof + 32;

bool decode_start(Robot& r, unsigned vr, const std::string& type, int& group, int& index,
                  int& count);

struct Instance {
  Instance(const char* name, Kind k, fmi3InstanceEnvironment env, fmi3LogMessageCallback cb,
           bool log, bool event_mode, const char* resources, const char* token)
      : instance_name(name), kind(k), environment(env), logger(cb), logging(log),
        event_mode_used(event_mode),
        robot(resources, token, kWindowsPaths, soafmu::FmiVersion::k3, decode_start) {}
  std::string instance_name;
  Kind kind;
  fmi3InstanceEnvironment environment;
  fmi3LogMessageCallback logger;
  bool logging;
  bool event_mode_used;  // CS: Event Mode after initialization (no events ever happen)
  unsigned categories = kAllCategories;
  unsigned phase = kInstantiated;
  unsigned last_good = kInstantiated;
  Robot robot;
  // Scratch of the derivative calls, preallocated.
  unsigned unknown_vr[kMaxElements], known_vr[kMaxElements];
  double unit_seed[kMaxElements], column[kMaxElements];
};

void log_raw(fmi3LogMessageCallback cb, fmi3InstanceEnvironment env, fmi3Status status,
             const char* category, const std::string& msg) {
  if (cb) cb(env, status, category, msg.c_str());  // FMI 3.0: a plain string, no format
}

// Warnings, discards and errors are always reported; limit messages unless their
// category was switched off; logAll only with debug logging on (as fmi2.cpp).
void log(Instance* inst, fmi3Status status, const std::string& msg, unsigned cat = 0) {
  if (cat == 0)
    cat = status >= fmi3Error     ? kCatError
          : status == fmi3Discard ? kCatDiscard
          : status == fmi3Warning ? kCatWarning
                                  : kCatAll;
  if (cat == kCatAll && !inst->logging) return;
  if (inst->logging && !(inst->categories & cat) && status < fmi3Warning) return;
  int bit = 0;
  while ((1u << bit) != cat) ++bit;
  log_raw(inst->logger, inst->environment, status, kCategoryNames[bit],
          inst->instance_name + ": " + msg);
}

fmi3Status fail(Instance* inst, const char* fn, const std::string& msg,
                fmi3Status status = fmi3Error) {
  log(inst, status, std::string(fn) + ": " + msg);
  if (status == fmi3Error) {
    if (inst->phase != kError) inst->last_good = inst->phase;
    inst->phase = kError;
  }
  return status;
}

bool allowed(Instance* inst, const char* fn, unsigned mask, int only_kind = -1) {
  if (only_kind >= 0 && inst->kind != static_cast<Kind>(only_kind)) {
    fail(inst, fn, std::string("not available in ") +
                       (inst->kind == kCoSimulation ? "co-simulation" : "model exchange"));
    return false;
  }
  if (!(inst->phase & mask)) {
    fail(inst, fn, std::string("called in ") + phase_name(inst->phase) +
                       ", where FMI 3.0 does not allow it");
    return false;
  }
  return true;
}

void log_lines(Instance* inst, const char* fn, std::string& lines, fmi3Status status,
               unsigned cat) {
  size_t start = 0;
  while (start < lines.size()) {
    const size_t end = lines.find('\n', start);
    log(inst, status, std::string(fn) + ": " + lines.substr(start, end - start), cat);
    start = end == std::string::npos ? lines.size() : end + 1;
  }
  lines.clear();
}

fmi3Status flush(Instance* inst, const char* fn, Status st) {
  Robot& r = inst->robot;
  fmi3Status out = fmi3OK;
  if (!r.infos.empty()) log_lines(inst, fn, r.infos, fmi3OK, kCatLimits);
  if (!r.warnings.empty()) {
    log_lines(inst, fn, r.warnings, fmi3Warning, kCatWarning);
    out = fmi3Warning;
  }
  switch (st) {
    case Status::kOk: return out;
    case Status::kWarning: return fmi3Warning;
    case Status::kDiscard: return fail(inst, fn, r.message, fmi3Discard);
    case Status::kError: return fail(inst, fn, r.message);
  }
  return out;
}

// ------------------------------------------------------------------ variables
int group_size(int g, int n) {
  return soafmu::kGroups[g].per_joint ? soafmu::kGroups[g].width * n : soafmu::kGroups[g].width;
}

bool ends_with(const char* s, const char* suffix) {
  const size_t a = std::strlen(s), b = std::strlen(suffix);
  return a >= b && std::strcmp(s + a - b, suffix) == 0;
}

struct ViewRow {
  int group, offset, width;
};
const ViewRow kViewRows[] = {
#define SOA_VIEW_ROW(g, offset, width, name) {g, offset, width},
    SOA_VIEWS(SOA_VIEW_ROW)
#undef SOA_VIEW_ROW
};

bool has_views(int g) {
  for (const ViewRow& v : kViewRows)
    if (v.group == g) return true;
  return false;
}

enum class Type { kFloat64, kInt32, kEnumeration };

Type type_of(int g) {
  if (!soafmu::kGroups[g].is_integer) return Type::kFloat64;
  return g == soafmu::kG_range_policy ? Type::kEnumeration : Type::kInt32;
}

// The FMI 3.0 variable with value reference vr: elements [index, index + count) of group.
bool decode3(const Robot& r, fmi3ValueReference vr, Type type, int& group, int& index,
             int& count, std::string& why) {
  const int g = static_cast<int>(vr / soafmu::kVrBlock);
  const int idx = static_cast<int>(vr % soafmu::kVrBlock);
  why = "unknown value reference " + std::to_string(vr);
  if (g >= soafmu::kNumGroups || idx >= group_size(g, r.n())) return false;
  const soafmu::GroupInfo& info = soafmu::kGroups[g];
  int c = 0;
  if (has_views(g)) {
    for (const ViewRow& v : kViewRows)
      if (v.group == g && v.offset == idx) c = v.width;
  } else if (ends_with(info.name, "[{k}]")) {
    c = idx == 0 ? group_size(g, r.n()) : 0;
  } else if (ends_with(info.name, "[{j}]")) {
    c = idx % info.width == 0 ? info.width : 0;
  } else {
    c = 1;
  }
  if (c == 0) {
    why += " (it names an element inside an array variable: use the array's reference)";
    return false;
  }
  if (type_of(g) != type) {
    why = r.variable_name(g, idx) + " (value reference " + std::to_string(vr) + ") is " +
          (type_of(g) == Type::kFloat64 ? "a Float64"
           : type_of(g) == Type::kInt32 ? "an Int32"
                                        : "an Enumeration (get/set it as Int64)") +
          " variable";
    return false;
  }
  group = g;
  index = idx;
  count = c;
  return true;
}

// The array name of an FMI 3.0 variable (its first element's name without the index).
std::string name3(const Robot& r, int g, int idx) {
  std::string name = r.variable_name(g, idx);
  const soafmu::GroupInfo& info = soafmu::kGroups[g];
  if (has_views(g) || ends_with(info.name, "[{k}]") || ends_with(info.name, "[{j}]")) {
    const size_t at = name.rfind('[');
    if (at != std::string::npos) name.erase(at);
  }
  return name;
}

bool is_lazy_output(int g) {
  return g == soafmu::kG_qdd || g == soafmu::kG_p_tip || g == soafmu::kG_quat_tip ||
         g == soafmu::kG_v_tip;
}

template <typename T>
fmi3Status get_values(Instance* inst, const char* fn, const fmi3ValueReference vr[], size_t nvr,
                      T values[], size_t nValues, Type type) {
  if (nvr == 0) return fmi3OK;
  if (!vr) return fail(inst, fn, "valueReferences is NULL");
  if (!values) return fail(inst, fn, "values is NULL");
  Robot& r = inst->robot;
  size_t at = 0;
  std::string why;
  for (size_t i = 0; i < nvr; ++i) {
    if (type == Type::kFloat64 && vr[i] == kTimeVr) {
      if (at + 1 > nValues) break;
      values[at++] = static_cast<T>(r.s.time);
      continue;
    }
    if (type == Type::kInt32 && vr[i] == kDofVr) {
      if (at + 1 > nValues) break;
      values[at++] = static_cast<T>(r.n());
      continue;
    }
    int g, idx, count;
    if (!decode3(r, vr[i], type, g, idx, count, why)) return fail(inst, fn, why);
    if (at + static_cast<size_t>(count) > nValues) {
      at += static_cast<size_t>(count);
      break;
    }
    if (is_lazy_output(g) && !r.s.outputs_valid && inst->phase != kError) {
      const Status st = r.update_outputs();
      if (st == Status::kError) return fail(inst, fn, r.message);
    }
    for (int e = 0; e < count; ++e) values[at++] = static_cast<T>(r.get_real(g, idx + e));
  }
  if (at != nValues) {
    size_t need = 0;
    std::string ignored;
    for (size_t i = 0; i < nvr; ++i) {
      int g, idx, count = 1;
      if (vr[i] != kTimeVr && vr[i] != kDofVr) decode3(r, vr[i], type, g, idx, count, ignored);
      need += static_cast<size_t>(count);
    }
    return fail(inst, fn, "nValues = " + std::to_string(nValues) + ", but the " +
                              std::to_string(nvr) + " variables have " + std::to_string(need) +
                              " elements");
  }
  return fmi3OK;
}

template <typename T>
fmi3Status set_values(Instance* inst, const char* fn, const fmi3ValueReference vr[], size_t nvr,
                      const T values[], size_t nValues, Type type) {
  if (nvr == 0) return fmi3OK;
  if (!vr) return fail(inst, fn, "valueReferences is NULL");
  if (!values) return fail(inst, fn, "values is NULL");
  Robot& r = inst->robot;
  std::string why;
  // Check every reference, its causality and the element count before changing anything.
  size_t need = 0;
  const bool before_sim = inst->phase & (kInstantiated | kInitialization);
  for (size_t i = 0; i < nvr; ++i) {
    if (vr[i] == kTimeVr) return fail(inst, fn, "time is the independent variable and cannot be set");
    if (vr[i] == kDofVr) return fail(inst, fn, "dof is a constant and cannot be set");
    int g, idx, count;
    if (!decode3(r, vr[i], type, g, idx, count, why)) return fail(inst, fn, why);
    const soafmu::GroupInfo& info = soafmu::kGroups[g];
    if (info.causality == soafmu::kOutput)
      return fail(inst, fn, name3(r, g, idx) + " is an output and cannot be set");
    if (info.causality == soafmu::kParameter) {
      const bool ok = before_sim || (info.variability == soafmu::kTunable &&
                                     (inst->phase & (kStepMode | kEventMode)));
      if (!ok)
        return fail(inst, fn, name3(r, g, idx) + " is a " +
                                  (info.variability == soafmu::kFixed ? "fixed" : "tunable") +
                                  " parameter and cannot be set in " + phase_name(inst->phase));
    }
    need += static_cast<size_t>(count);
  }
  if (need != nValues)
    return fail(inst, fn, "nValues = " + std::to_string(nValues) + ", but the " +
                              std::to_string(nvr) + " variables have " + std::to_string(need) +
                              " elements");
  size_t at = 0;
  for (size_t i = 0; i < nvr; ++i) {
    int g, idx, count;
    decode3(r, vr[i], type, g, idx, count, why);
    for (int e = 0; e < count; ++e) {
      const Status st = r.set_real(g, idx + e, static_cast<double>(values[at++]));
      if (st != Status::kOk) return flush(inst, fn, st);
    }
    if (before_sim && (g == soafmu::kG_q0 || g == soafmu::kG_qd0)) r.apply_initial_state();
  }
  return fmi3OK;
}

// ------------------------------------------------------------------ start values
// The FMI 3.0 variable a start in modelDescription.xml declares (for Robot's reader).
bool decode_start(Robot& r, unsigned vr, const std::string& type, int& group, int& index,
                  int& count) {
  const Type t = type == "Float64" ? Type::kFloat64
                 : type == "Int32" ? Type::kInt32
                                   : Type::kEnumeration;
  std::string why;
  return decode3(r, vr, t, group, index, count, why);
}

Instance* instantiate(const char* fn, Kind kind, fmi3String instanceName,
                      fmi3String instantiationToken, fmi3String resourcePath,
                      fmi3Boolean loggingOn, bool event_mode,
                      fmi3InstanceEnvironment env, fmi3LogMessageCallback logger) {
  const char* name = instanceName ? instanceName : "";
  const std::string prefix = std::string(name) + ": " + fn + ": ";
  try {
    if (!instanceName || !*instanceName) {
      log_raw(logger, env, fmi3Error, "logStatusError", prefix + "instanceName is empty");
      return nullptr;
    }
    if (!instantiationToken || !resourcePath) {
      log_raw(logger, env, fmi3Error, "logStatusError",
              prefix + "instantiationToken and resourcePath are required (the robot is read "
                       "from resources/robot.txt)");
      return nullptr;
    }
    return new Instance(name, kind, env, logger, loggingOn, event_mode, resourcePath,
                        instantiationToken);
  } catch (const std::exception& e) {
    log_raw(logger, env, fmi3Error, "logStatusError", prefix + e.what());
  } catch (...) {
    log_raw(logger, env, fmi3Error, "logStatusError", prefix + "internal error");
  }
  return nullptr;
}

// Scalar value references (FMI 2.0 numbering) of the elements of FMI 3.0 variables.
bool expand(Instance* inst, const char* fn, const fmi3ValueReference vr[], size_t nvr,
            unsigned* out, size_t expected, const char* what) {
  Robot& r = inst->robot;
  size_t at = 0;
  std::string why;
  for (size_t i = 0; i < nvr; ++i) {
    int g, idx, count;
    if (!decode3(r, vr[i], Type::kFloat64, g, idx, count, why)) {
      fail(inst, fn, why);
      return false;
    }
    if (at + static_cast<size_t>(count) > static_cast<size_t>(kMaxElements)) {
      fail(inst, fn, std::string("too many ") + what + " elements");
      return false;
    }
    for (int e = 0; e < count; ++e) out[at++] = static_cast<unsigned>(g * soafmu::kVrBlock + idx + e);
  }
  if (at != expected) {
    fail(inst, fn, std::string("the ") + what + " have " + std::to_string(at) +
                       " elements, but the array passed has " + std::to_string(expected));
    return false;
  }
  return true;
}

#define FMI_BEGIN(fn, mask, kind)                          \
  Instance* inst = static_cast<Instance*>(instance);       \
  if (!inst) return fmi3Error;                             \
  const char* const kFn = fn;                              \
  if (!allowed(inst, kFn, mask, kind)) return fmi3Error;   \
  try {
#define FMI_END                                                                  \
  }                                                                              \
  catch (const std::exception& e) {                                              \
    return fail(inst, kFn, std::string("internal error: ") + e.what());          \
  }                                                                              \
  catch (...) {                                                                  \
    return fail(inst, kFn, "internal error");                                    \
  }

#define NEED(ptr) \
  if ((ptr) == nullptr) return fail(inst, kFn, #ptr " is NULL");

// Entry points of interfaces and types this FMU does not declare.
#define UNSUPPORTED(fn, what)                       \
  FMI_BEGIN(fn, kAnyAlive, -1)                      \
  return fail(inst, kFn, what " (not declared in modelDescription.xml)"); \
  FMI_END

}  // namespace

extern "C" {

const char* fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
  FMI_BEGIN("fmi3SetDebugLogging", kAnyAlive, -1)
  if (nCategories > 0) NEED(categories);
  unsigned mask = nCategories == 0 ? kAllCategories : 0u;
  for (size_t i = 0; i < nCategories; ++i) {
    const std::string cat = categories[i] ? categories[i] : "";
    unsigned bit = 0;
    for (int b = 0; b < kNumCategories; ++b)
      if (cat == kCategoryNames[b]) bit = 1u << b;
    if (bit == 0)
      return fail(inst, kFn, "unknown log category '" + cat + "' (declared: logStatusWarning, "
                             "logStatusDiscard, logStatusError, logLimits, logAll)");
    mask |= bit;
  }
  inst->logging = loggingOn;
  inst->categories = mask;
  return fmi3OK;
  FMI_END
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
  (void)visible;
  return instantiate("fmi3InstantiateModelExchange", kModelExchange, instanceName,
                     instantiationToken, resourcePath, loggingOn, false, instanceEnvironment,
                     logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
  // No intermediate updates and no early return (providesIntermediateUpdate = false,
  // mightReturnEarlyFromDoStep = false): those arguments change nothing.
  (void)visible, (void)earlyReturnAllowed, (void)requiredIntermediateVariables,
      (void)nRequiredIntermediateVariables, (void)intermediateUpdate;
  return instantiate("fmi3InstantiateCoSimulation", kCoSimulation, instanceName,
                     instantiationToken, resourcePath, loggingOn, eventModeUsed,
                     instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
  (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn,
      (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
  try {
    log_raw(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
            std::string(instanceName ? instanceName : "") +
                ": fmi3InstantiateScheduledExecution: the FMU has no scheduled-execution "
                "interface (co-simulation and model exchange only)");
  } catch (...) {
  }
  return nullptr;
}

void fmi3FreeInstance(fmi3Instance instance) {
  try {
    delete static_cast<Instance*>(instance);
  } catch (...) {
  }
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
  FMI_BEGIN("fmi3EnterInitializationMode", kInstantiated, -1)
  (void)toleranceDefined, (void)tolerance;  // fixed-step RK4 (CS); ME: the importer's solver
  if (!std::isfinite(startTime)) return fail(inst, kFn, "startTime is not finite");
  if (stopTimeDefined && !(stopTime >= startTime))
    return fail(inst, kFn, "stopTime must be >= startTime");
  inst->robot.s.time = startTime;
  inst->phase = kInitialization;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
  FMI_BEGIN("fmi3ExitInitializationMode", kInitialization, -1)
  Robot& r = inst->robot;
  r.apply_initial_state();
  Status st = r.check_ranges();
  if (st != Status::kError) st = r.ensure_model();
  if (st != Status::kError) st = r.check_limits();
  const fmi3Status out = flush(inst, kFn, st);
  if (out <= fmi3Warning)
    inst->phase = inst->kind == kCoSimulation && !inst->event_mode_used ? kStepMode : kEventMode;
  return out;
  FMI_END
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
  FMI_BEGIN("fmi3EnterEventMode", kStepMode | kEventMode | kContinuousTime, -1)
  if (inst->kind == kCoSimulation && !inst->event_mode_used)
    return fail(inst, kFn, "Event Mode is used only when instantiated with eventModeUsed = true");
  inst->phase = kEventMode;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
  FMI_BEGIN("fmi3Terminate", kStepMode | kEventMode | kContinuousTime, -1)
  inst->phase = kTerminated;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3Reset(fmi3Instance instance) {
  FMI_BEGIN("fmi3Reset", kAnyAlive, -1)
  inst->robot.reset();
  inst->phase = kInstantiated;
  return fmi3OK;
  FMI_END
}

// ------------------------------------------------------------------ get / set
fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
  FMI_BEGIN("fmi3GetFloat64", kAfterInit, -1)
  return get_values(inst, kFn, valueReferences, nValueReferences, values, nValues,
                    Type::kFloat64);
  FMI_END
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
  FMI_BEGIN("fmi3SetFloat64", kSettable, -1)
  return set_values(inst, kFn, valueReferences, nValueReferences, values, nValues,
                    Type::kFloat64);
  FMI_END
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues) {
  FMI_BEGIN("fmi3GetInt32", kAfterInit, -1)
  return get_values(inst, kFn, valueReferences, nValueReferences, values, nValues, Type::kInt32);
  FMI_END
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues) {
  FMI_BEGIN("fmi3SetInt32", kSettable, -1)
  return set_values(inst, kFn, valueReferences, nValueReferences, values, nValues, Type::kInt32);
  FMI_END
}

// Enumerations (range_policy) are got and set as Int64 (FMI 3.0 section 2.4.7.5).
fmi3Status fmi3GetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int64 values[], size_t nValues) {
  FMI_BEGIN("fmi3GetInt64", kAfterInit, -1)
  return get_values(inst, kFn, valueReferences, nValueReferences, values, nValues,
                    Type::kEnumeration);
  FMI_END
}

fmi3Status fmi3SetInt64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int64 values[], size_t nValues) {
  FMI_BEGIN("fmi3SetInt64", kSettable, -1)
  return set_values(inst, kFn, valueReferences, nValueReferences, values, nValues,
                    Type::kEnumeration);
  FMI_END
}

// Types the FMU has no variables of: any value reference is unknown.
#define NO_VARIABLES(Name, T, mask)                                                      \
  fmi3Status Name(fmi3Instance instance, const fmi3ValueReference valueReferences[],     \
                  size_t nValueReferences, T values[], size_t nValues) {                 \
    FMI_BEGIN(#Name, mask, -1)                                                            \
    (void)values, (void)nValues;                                                          \
    if (nValueReferences == 0) return fmi3OK;                                             \
    NEED(valueReferences);                                                                \
    return fail(inst, kFn, "unknown value reference " + std::to_string(valueReferences[0]) + \
                               " (the FMU has no variable of this type)");                \
    FMI_END                                                                               \
  }

NO_VARIABLES(fmi3GetFloat32, fmi3Float32, kAfterInit)
NO_VARIABLES(fmi3GetInt8, fmi3Int8, kAfterInit)
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8, kAfterInit)
NO_VARIABLES(fmi3GetInt16, fmi3Int16, kAfterInit)
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16, kAfterInit)
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32, kAfterInit)
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64, kAfterInit)
NO_VARIABLES(fmi3GetBoolean, fmi3Boolean, kAfterInit)
NO_VARIABLES(fmi3GetString, fmi3String, kAfterInit)
NO_VARIABLES(fmi3SetFloat32, const fmi3Float32, kSettable)
NO_VARIABLES(fmi3SetInt8, const fmi3Int8, kSettable)
NO_VARIABLES(fmi3SetUInt8, const fmi3UInt8, kSettable)
NO_VARIABLES(fmi3SetInt16, const fmi3Int16, kSettable)
NO_VARIABLES(fmi3SetUInt16, const fmi3UInt16, kSettable)
NO_VARIABLES(fmi3SetUInt32, const fmi3UInt32, kSettable)
NO_VARIABLES(fmi3SetUInt64, const fmi3UInt64, kSettable)
NO_VARIABLES(fmi3SetBoolean, const fmi3Boolean, kSettable)
NO_VARIABLES(fmi3SetString, const fmi3String, kSettable)
#undef NO_VARIABLES

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
  FMI_BEGIN("fmi3GetBinary", kAfterInit, -1)
  (void)valueSizes, (void)values, (void)nValues;
  if (nValueReferences == 0) return fmi3OK;
  NEED(valueReferences);
  return fail(inst, kFn, "unknown value reference " + std::to_string(valueReferences[0]) +
                             " (the FMU has no Binary variables)");
  FMI_END
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
  FMI_BEGIN("fmi3SetBinary", kSettable, -1)
  (void)valueSizes, (void)values, (void)nValues;
  if (nValueReferences == 0) return fmi3OK;
  NEED(valueReferences);
  return fail(inst, kFn, "unknown value reference " + std::to_string(valueReferences[0]) +
                             " (the FMU has no Binary variables)");
  FMI_END
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
  (void)valueReferences, (void)nValueReferences, (void)values;
  UNSUPPORTED("fmi3GetClock", "the FMU has no clocks")
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
  (void)valueReferences, (void)nValueReferences, (void)values;
  UNSUPPORTED("fmi3SetClock", "the FMU has no clocks")
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t* nDependencies) {
  (void)valueReference, (void)nDependencies;
  UNSUPPORTED("fmi3GetNumberOfVariableDependencies",
              "per-element dependencies are not provided (providesPerElementDependencies = "
              "false): see <ModelStructure>")
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
  (void)dependent, (void)elementIndicesOfDependent, (void)independents,
      (void)elementIndicesOfIndependents, (void)dependencyKinds, (void)nDependencies;
  UNSUPPORTED("fmi3GetVariableDependencies",
              "per-element dependencies are not provided (providesPerElementDependencies = "
              "false): see <ModelStructure>")
}

// ------------------------------------------------------------------ FMU state
fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
  FMI_BEGIN("fmi3GetFMUState", kAnyAlive, -1)
  NEED(FMUState);
  State* s = static_cast<State*>(*FMUState);
  if (!s) s = new State;
  *s = inst->robot.s;
  *FMUState = s;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
  FMI_BEGIN("fmi3SetFMUState", kAnyAlive, -1)
  NEED(FMUState);
  const State* s = static_cast<const State*>(FMUState);
  if (s->magic != soafmu::kStateMagic || s->guid_hash != inst->robot.s.guid_hash ||
      s->n != inst->robot.n())
    return fail(inst, kFn, "the FMU state belongs to another FMU (instantiationToken or dof "
                           "differs)");
  std::string why;
  if (!inst->robot.check_state(*s, why))
    return fail(inst, kFn, "the FMU state is refused: its " + why);
  inst->robot.s = *s;
  inst->robot.s.params_dirty = 1;  // the models are rebuilt from the restored parameters
  inst->robot.s.outputs_valid = 0;
  if (inst->phase == kError) inst->phase = inst->last_good;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState* FMUState) {
  FMI_BEGIN("fmi3FreeFMUState", kAnyAlive, -1)
  if (!FMUState) return fmi3OK;
  delete static_cast<State*>(*FMUState);
  *FMUState = nullptr;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t* size) {
  FMI_BEGIN("fmi3SerializedFMUStateSize", kAnyAlive, -1)
  NEED(FMUState);
  NEED(size);
  *size = soafmu::kSerializedStateSize;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
  FMI_BEGIN("fmi3SerializeFMUState", kAnyAlive, -1)
  NEED(FMUState);
  NEED(serializedState);
  if (size < soafmu::kSerializedStateSize)
    return fail(inst, kFn, "buffer of " + std::to_string(size) + " bytes, need " +
                               std::to_string(soafmu::kSerializedStateSize));
  soafmu::serialize_state(*static_cast<const State*>(FMUState), serializedState);
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState* FMUState) {
  FMI_BEGIN("fmi3DeserializeFMUState", kAnyAlive, -1)
  NEED(serializedState);
  NEED(FMUState);
  State tmp;
  std::string why;
  if (!soafmu::deserialize_state(serializedState, size, inst->robot.s.guid_hash,
                                 inst->robot.n(), tmp, why))
    return fail(inst, kFn, why);
  if (!inst->robot.check_state(tmp, why))
    return fail(inst, kFn, "the serialized state is refused: its " + why);
  State* s = static_cast<State*>(*FMUState);
  if (!s) s = new State;
  *s = tmp;
  *FMUState = s;
  return fmi3OK;
  FMI_END
}

// ------------------------------------------------------------------ derivatives
// sensitivity = J seed, J = d unknowns / d knowns (inputs; ME: also the states).
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
  FMI_BEGIN("fmi3GetDirectionalDerivative", kAfterInit & ~(kError | kTerminated), -1)
  if (nUnknowns == 0) return fmi3OK;
  NEED(unknowns);
  NEED(sensitivity);
  if (nKnowns > 0) {
    NEED(knowns);
    NEED(seed);
  }
  if (!expand(inst, kFn, unknowns, nUnknowns, inst->unknown_vr, nSensitivity, "unknowns") ||
      !expand(inst, kFn, knowns, nKnowns, inst->known_vr, nSeed, "knowns"))
    return fmi3Error;
  const Status st = inst->robot.directional_derivative(
      inst->unknown_vr, nSensitivity, inst->known_vr, nSeed, seed, sensitivity,
      inst->kind == kModelExchange);
  return flush(inst, kFn, st);
  FMI_END
}

// sensitivity = J^T seed (the row vector seed^T J), column by column of J: one
// directional derivative per known element, so J^T seed is the transpose of the
// directional derivative exactly (the same columns).
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
  FMI_BEGIN("fmi3GetAdjointDerivative", kAfterInit & ~(kError | kTerminated), -1)
  if (nKnowns == 0) return fmi3OK;
  NEED(knowns);
  NEED(sensitivity);
  if (nUnknowns > 0) {
    NEED(unknowns);
    NEED(seed);
  }
  if (!expand(inst, kFn, unknowns, nUnknowns, inst->unknown_vr, nSeed, "unknowns") ||
      !expand(inst, kFn, knowns, nKnowns, inst->known_vr, nSensitivity, "knowns"))
    return fmi3Error;
  for (size_t i = 0; i < nSeed; ++i)
    if (!std::isfinite(seed[i]))
      return fail(inst, kFn, "seed element " + std::to_string(i) + " is not finite");
  const double one = 1.0;
  for (size_t j = 0; j < nSensitivity; ++j) {
    const Status st = inst->robot.directional_derivative(
        inst->unknown_vr, nSeed, inst->known_vr + j, 1, &one, inst->column,
        inst->kind == kModelExchange);
    if (st != Status::kOk) return flush(inst, kFn, st);
    double sum = 0.0;
    for (size_t i = 0; i < nSeed; ++i) sum += seed[i] * inst->column[i];
    sensitivity[j] = sum;
  }
  return fmi3OK;
  FMI_END
}

// ------------------------------------------------------------------ configuration, clocks
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
  UNSUPPORTED("fmi3EnterConfigurationMode", "the FMU has no structural parameters")
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
  UNSUPPORTED("fmi3ExitConfigurationMode", "the FMU has no structural parameters")
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[]) {
  (void)valueReferences, (void)nValueReferences, (void)intervals, (void)qualifiers;
  UNSUPPORTED("fmi3GetIntervalDecimal", "the FMU has no clocks")
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[]) {
  (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions,
      (void)qualifiers;
  UNSUPPORTED("fmi3GetIntervalFraction", "the FMU has no clocks")
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[]) {
  (void)valueReferences, (void)nValueReferences, (void)shifts;
  UNSUPPORTED("fmi3GetShiftDecimal", "the FMU has no clocks")
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[]) {
  (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
  UNSUPPORTED("fmi3GetShiftFraction", "the FMU has no clocks")
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[]) {
  (void)valueReferences, (void)nValueReferences, (void)intervals;
  UNSUPPORTED("fmi3SetIntervalDecimal", "the FMU has no clocks")
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[]) {
  (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
  UNSUPPORTED("fmi3SetIntervalFraction", "the FMU has no clocks")
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[]) {
  (void)valueReferences, (void)nValueReferences, (void)shifts;
  UNSUPPORTED("fmi3SetShiftDecimal", "the FMU has no clocks")
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[]) {
  (void)valueReferences, (void)nValueReferences, (void)counters, (void)resolutions;
  UNSUPPORTED("fmi3SetShiftFraction", "the FMU has no clocks")
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
  UNSUPPORTED("fmi3EvaluateDiscreteStates", "the FMU has no discrete states "
              "(providesEvaluateDiscreteStates = false)")
}

// No discrete states and no events: nothing changes in Event Mode.
fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean* discreteStatesNeedUpdate,
                                    fmi3Boolean* terminateSimulation,
                                    fmi3Boolean* nominalsOfContinuousStatesChanged,
                                    fmi3Boolean* valuesOfContinuousStatesChanged,
                                    fmi3Boolean* nextEventTimeDefined,
                                    fmi3Float64* nextEventTime) {
  FMI_BEGIN("fmi3UpdateDiscreteStates", kEventMode, -1)
  NEED(discreteStatesNeedUpdate);
  NEED(terminateSimulation);
  NEED(nominalsOfContinuousStatesChanged);
  NEED(valuesOfContinuousStatesChanged);
  NEED(nextEventTimeDefined);
  NEED(nextEventTime);
  *discreteStatesNeedUpdate = false;
  *terminateSimulation = false;
  *nominalsOfContinuousStatesChanged = false;
  *valuesOfContinuousStatesChanged = false;
  *nextEventTimeDefined = false;
  *nextEventTime = 0.0;
  return fmi3OK;
  FMI_END
}

// ------------------------------------------------------------------ model exchange
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
  FMI_BEGIN("fmi3EnterContinuousTimeMode", kEventMode, kModelExchange)
  inst->phase = kContinuousTime;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean* enterEventMode,
                                       fmi3Boolean* terminateSimulation) {
  FMI_BEGIN("fmi3CompletedIntegratorStep", kContinuousTime, kModelExchange)
  (void)noSetFMUStatePriorToCurrentPoint;
  NEED(enterEventMode);
  NEED(terminateSimulation);
  *enterEventMode = false;
  *terminateSimulation = false;
  return flush(inst, kFn, inst->robot.check_limits());
  FMI_END
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
  FMI_BEGIN("fmi3SetTime", kEventMode | kContinuousTime, kModelExchange)
  if (!std::isfinite(time)) return fail(inst, kFn, "time is not finite");
  inst->robot.s.time = time;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  FMI_BEGIN("fmi3SetContinuousStates", kContinuousTime, kModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nContinuousStates != 2 * n)
    return fail(inst, kFn, "nContinuousStates = " + std::to_string(nContinuousStates) +
                               ", expected " + std::to_string(2 * n));
  NEED(continuousStates);
  for (size_t i = 0; i < 2 * n; ++i)
    if (!std::isfinite(continuousStates[i]))
      return fail(inst, kFn, r.variable_name(i < n ? soafmu::kG_q : soafmu::kG_qd,
                                             static_cast<int>(i % n)) +
                                 " (continuous state " + std::to_string(i) + ") is not finite");
  std::memcpy(r.s.q, continuousStates, n * sizeof(double));
  std::memcpy(r.s.qd, continuousStates + n, n * sizeof(double));
  r.s.outputs_valid = 0;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
  FMI_BEGIN("fmi3GetContinuousStateDerivatives", kAfterInit, kModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nContinuousStates != 2 * n)
    return fail(inst, kFn, "nContinuousStates = " + std::to_string(nContinuousStates) +
                               ", expected " + std::to_string(2 * n));
  NEED(derivatives);
  const Status st = r.update_outputs();
  if (st == Status::kError) return fail(inst, kFn, r.message);
  std::memcpy(derivatives, r.s.qd, n * sizeof(double));
  std::memcpy(derivatives + n, r.s.qdd, n * sizeof(double));
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
  FMI_BEGIN("fmi3GetEventIndicators", kAfterInit, kModelExchange)
  (void)eventIndicators;
  if (nEventIndicators != 0)
    return fail(inst, kFn, "nEventIndicators = " + std::to_string(nEventIndicators) +
                               ", the FMU has no event indicators");
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
  FMI_BEGIN("fmi3GetContinuousStates", kAfterInit, kModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nContinuousStates != 2 * n)
    return fail(inst, kFn, "nContinuousStates = " + std::to_string(nContinuousStates) +
                               ", expected " + std::to_string(2 * n));
  NEED(continuousStates);
  std::memcpy(continuousStates, r.s.q, n * sizeof(double));
  std::memcpy(continuousStates + n, r.s.qd, n * sizeof(double));
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
  FMI_BEGIN("fmi3GetNominalsOfContinuousStates", kAnyAlive, kModelExchange)
  const size_t n = static_cast<size_t>(inst->robot.n());
  if (nContinuousStates != 2 * n)
    return fail(inst, kFn, "nContinuousStates = " + std::to_string(nContinuousStates) +
                               ", expected " + std::to_string(2 * n));
  NEED(nominals);
  for (size_t i = 0; i < nContinuousStates; ++i) nominals[i] = 1.0;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t* nEventIndicators) {
  FMI_BEGIN("fmi3GetNumberOfEventIndicators", kAnyAlive, kModelExchange)
  NEED(nEventIndicators);
  *nEventIndicators = 0;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t* nContinuousStates) {
  FMI_BEGIN("fmi3GetNumberOfContinuousStates", kAnyAlive, kModelExchange)
  NEED(nContinuousStates);
  *nContinuousStates = 2 * static_cast<size_t>(inst->robot.n());
  return fmi3OK;
  FMI_END
}

// ------------------------------------------------------------------ co-simulation
fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
  FMI_BEGIN("fmi3EnterStepMode", kEventMode, kCoSimulation)
  inst->phase = kStepMode;
  return fmi3OK;
  FMI_END
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
  FMI_BEGIN("fmi3GetOutputDerivatives", kAfterInit, kCoSimulation)
  (void)valueReferences, (void)orders, (void)values, (void)nValues;
  if (nValueReferences == 0) return fmi3OK;
  return fail(inst, kFn, "output derivatives are not provided (maxOutputDerivativeOrder = 0)");
  FMI_END
}

// floor(H / h_internal) RK4 steps, then one shorter step (model.cpp: Robot::do_step).
// Never an event, never an early return.
fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean* eventHandlingNeeded, fmi3Boolean* terminateSimulation,
                      fmi3Boolean* earlyReturn, fmi3Float64* lastSuccessfulTime) {
  FMI_BEGIN("fmi3DoStep", kStepMode, kCoSimulation)
  (void)noSetFMUStatePriorToCurrentPoint;
  NEED(eventHandlingNeeded);
  NEED(terminateSimulation);
  NEED(earlyReturn);
  NEED(lastSuccessfulTime);
  Robot& r = inst->robot;
  const double t = r.s.time;
  *eventHandlingNeeded = false;
  *terminateSimulation = false;
  *earlyReturn = false;
  *lastSuccessfulTime = t;
  if (!std::isfinite(currentCommunicationPoint) ||
      std::abs(currentCommunicationPoint - t) > 1e-9 * std::max(1.0, std::abs(t)))
    return fail(inst, kFn, "currentCommunicationPoint = " +
                               std::to_string(currentCommunicationPoint) +
                               " differs from the FMU time " + std::to_string(t));
  r.s.time = currentCommunicationPoint;
  // A discarded step keeps the state (and the time) at its start: the importer may
  // retry a shorter step from the same point.
  const fmi3Status st = flush(inst, kFn, r.do_step(communicationStepSize));
  *lastSuccessfulTime = r.s.time;
  return st;
  FMI_END
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
  (void)clockReference, (void)activationTime;
  UNSUPPORTED("fmi3ActivateModelPartition", "the FMU has no scheduled-execution interface")
}

}  // extern "C"
