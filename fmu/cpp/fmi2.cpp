// The FMI 2.0 layer: call-sequence masks, argument checks, logging; the model is in
// model.cpp. Every entry point catches everything: no exception crosses the C ABI.
// Only the fmi2* symbols are exported (fmi2Functions.h marks them visible, the rest
// is hidden by -fvisibility=hidden and the version script exports.map).
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <new>
#include <string>

#include "fmi2Functions.h"
#include "model.hpp"

namespace {

using soafmu::Robot;
using soafmu::State;
using soafmu::Status;

// Model states of FMI 2.0 (sections 3.2.3 and 4.2.4), one bit each.
enum Phase : unsigned {
  kInstantiated = 1u << 0,
  kInitialization = 1u << 1,
  kStepComplete = 1u << 2,   // CS
  kEventMode = 1u << 3,      // ME
  kContinuousTime = 1u << 4, // ME
  kTerminated = 1u << 5,
  kError = 1u << 6,
};
constexpr unsigned kAnyAlive = kInstantiated | kInitialization | kStepComplete | kEventMode |
                               kContinuousTime | kTerminated | kError;
constexpr unsigned kAfterInit =
    kInitialization | kStepComplete | kEventMode | kContinuousTime | kTerminated | kError;

const char* phase_name(unsigned p) {
  switch (p) {
    case kInstantiated: return "instantiated";
    case kInitialization: return "initializationMode";
    case kStepComplete: return "stepComplete";
    case kEventMode: return "eventMode";
    case kContinuousTime: return "continuousTimeMode";
    case kTerminated: return "terminated";
    case kError: return "error";
  }
  return "?";
}

#ifdef _WIN32
constexpr bool kWindowsPaths = true;
#else
constexpr bool kWindowsPaths = false;
#endif

// The log categories of modelDescription.xml <LogCategories>, one bit each.
enum Category : unsigned {
  kCatWarning = 1u << 0,  // logStatusWarning
  kCatDiscard = 1u << 1,  // logStatusDiscard
  kCatError = 1u << 2,    // logStatusError
  kCatLimits = 1u << 3,   // logLimits: limit excursions under range_policy = 1 (log)
  kCatAll = 1u << 4,      // logAll: everything else (debug)
};
constexpr unsigned kAllCategories = kCatWarning | kCatDiscard | kCatError | kCatLimits | kCatAll;
const char* const kCategoryNames[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                      "logLimits", "logAll"};

// FMI 2.0 numbering: a value reference names one scalar, Reals and Integers apart.
bool decode2(Robot& r, unsigned vr, const std::string& type, int& group, int& index,
             int& count) {
  count = 1;
  return type == "Integer" ? r.decode_integer(vr, group, index) : r.decode(vr, group, index);
}

struct Instance {
  Instance(const char* name, fmi2Type t, const fmi2CallbackFunctions* f, bool log,
           const char* resources, const char* guid)
      : instance_name(name), type(t), callbacks(*f), logging(log),
        robot(resources, guid, kWindowsPaths, soafmu::FmiVersion::k2, decode2) {}
  std::string instance_name;
  fmi2Type type;
  fmi2CallbackFunctions callbacks;
  bool logging;                        // debug logging (fmi2SetDebugLogging / loggingOn)
  unsigned categories = kAllCategories;  // categories enabled by fmi2SetDebugLogging
  unsigned phase = kInstantiated;
  unsigned last_good = kInstantiated;
  bool step_failed = false;  // FMI 2.0 stepFailed: a doStep returned fmi2Discard
  Robot robot;
};

// The logger is a printf-style function: pass the message as the format with '%' escaped.
void log_raw(const fmi2CallbackFunctions& cb, const char* name, fmi2Status status,
             const char* category, const std::string& msg) {
  if (!cb.logger) return;
  std::string esc;
  esc.reserve(msg.size());
  for (char c : msg) {
    esc += c;
    if (c == '%') esc += '%';
  }
  cb.logger(cb.componentEnvironment, name, status, category, esc.c_str());
}

// Warnings, discards and errors are always reported; limit messages (range_policy = 1,
// what that policy asks for) unless their category was switched off; logAll only with
// debug logging on.
void log(Instance* inst, fmi2Status status, const std::string& msg, unsigned cat = 0) {
  if (cat == 0)
    cat = status >= fmi2Error     ? kCatError
          : status == fmi2Discard ? kCatDiscard
          : status == fmi2Warning ? kCatWarning
                                  : kCatAll;
  if (cat == kCatAll && !inst->logging) return;
  if (inst->logging && !(inst->categories & cat) && status < fmi2Warning) return;
  int bit = 0;
  while ((1u << bit) != cat) ++bit;
  log_raw(inst->callbacks, inst->instance_name.c_str(), status, kCategoryNames[bit], msg);
}

fmi2Status fail(Instance* inst, const char* fn, const std::string& msg,
                fmi2Status status = fmi2Error) {
  log(inst, status, std::string(fn) + ": " + msg);
  if (status == fmi2Error) {
    if (inst->phase != kError) inst->last_good = inst->phase;
    inst->phase = kError;
  }
  return status;
}

// Check the call is allowed in the current phase for this interface type.
bool allowed(Instance* inst, const char* fn, unsigned mask, int only_type = -1) {
  if (only_type >= 0 && inst->type != static_cast<fmi2Type>(only_type)) {
    fail(inst, fn, std::string("not available in ") +
                       (inst->type == fmi2CoSimulation ? "co-simulation" : "model exchange"));
    return false;
  }
  if (!(inst->phase & mask)) {
    fail(inst, fn, std::string("called in state ") + phase_name(inst->phase) +
                       ", where FMI 2.0 does not allow it");
    return false;
  }
  return true;
}

fmi2Status flush(Instance* inst, const char* fn, Status st) {
  Robot& r = inst->robot;
  fmi2Status out = fmi2OK;
  if (!r.infos.empty()) {
    size_t start = 0;
    while (start < r.infos.size()) {
      const size_t end = r.infos.find('\n', start);
      log(inst, fmi2OK, std::string(fn) + ": " + r.infos.substr(start, end - start), kCatLimits);
      start = end == std::string::npos ? r.infos.size() : end + 1;
    }
    r.infos.clear();
  }
  if (!r.warnings.empty()) {
    size_t start = 0;
    while (start < r.warnings.size()) {
      const size_t end = r.warnings.find('\n', start);
      log(inst, fmi2Warning, std::string(fn) + ": " + r.warnings.substr(start, end - start));
      start = end == std::string::npos ? r.warnings.size() : end + 1;
    }
    r.warnings.clear();
    out = fmi2Warning;
  }
  switch (st) {
    case Status::kOk: return out;
    case Status::kWarning: return fmi2Warning;
    case Status::kDiscard: return fail(inst, fn, r.message, fmi2Discard);
    case Status::kError: return fail(inst, fn, r.message);
  }
  return out;
}

#define FMI_BEGIN(fn, mask, type)                          \
  Instance* inst = static_cast<Instance*>(c);              \
  if (!inst) return fmi2Error;                             \
  const char* const kFn = fn;                              \
  if (!allowed(inst, kFn, mask, type)) return fmi2Error;   \
  try {
#define FMI_END                                                                  \
  }                                                                              \
  catch (const std::exception& e) {                                              \
    return fail(inst, kFn, std::string("internal error: ") + e.what());          \
  }                                                                              \
  catch (...) {                                                                  \
    return fail(inst, kFn, "internal error");                                    \
  }

#define NEED(ptr)                                                   \
  if ((ptr) == nullptr) return fail(inst, kFn, #ptr " is NULL");

}  // namespace

extern "C" {

const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions* functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
  (void)visible;
  if (!functions) return nullptr;
  const char* name = instanceName ? instanceName : "";
  try {
    if (!instanceName || !*instanceName) {
      log_raw(*functions, name, fmi2Error, "logStatusError",
              "fmi2Instantiate: instanceName is empty");
      return nullptr;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
      log_raw(*functions, name, fmi2Error, "logStatusError", "fmi2Instantiate: bad fmuType");
      return nullptr;
    }
    if (!fmuGUID || !fmuResourceLocation) {
      log_raw(*functions, name, fmi2Error, "logStatusError",
              "fmi2Instantiate: fmuGUID and fmuResourceLocation are required");
      return nullptr;
    }
    return new Instance(name, fmuType, functions, loggingOn != fmi2False, fmuResourceLocation,
                        fmuGUID);
  } catch (const std::exception& e) {
    log_raw(*functions, name, fmi2Error, "logStatusError",
            std::string("fmi2Instantiate: ") + e.what());
  } catch (...) {
    log_raw(*functions, name, fmi2Error, "logStatusError", "fmi2Instantiate: internal error");
  }
  return nullptr;
}

void fmi2FreeInstance(fmi2Component c) {
  try {
    delete static_cast<Instance*>(c);
  } catch (...) {
  }
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
  FMI_BEGIN("fmi2SetDebugLogging", kAnyAlive, -1)
  if (nCategories > 0) NEED(categories);
  unsigned mask = nCategories == 0 ? kAllCategories : 0u;
  for (size_t i = 0; i < nCategories; ++i) {
    const std::string cat = categories[i] ? categories[i] : "";
    unsigned bit = 0;
    for (unsigned b = 0; b < 5; ++b)
      if (cat == kCategoryNames[b]) bit = 1u << b;
    if (bit == 0)
      return fail(inst, kFn, "unknown log category '" + cat + "' (declared: logStatusWarning, "
                             "logStatusDiscard, logStatusError, logLimits, logAll)");
    mask |= bit;
  }
  inst->logging = loggingOn != fmi2False;
  inst->categories = mask;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
  FMI_BEGIN("fmi2SetupExperiment", kInstantiated, -1)
  (void)toleranceDefined;
  (void)tolerance;
  if (!std::isfinite(startTime)) return fail(inst, kFn, "startTime is not finite");
  if (stopTimeDefined && !(stopTime >= startTime))
    return fail(inst, kFn, "stopTime must be >= startTime");
  inst->robot.s.time = startTime;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
  FMI_BEGIN("fmi2EnterInitializationMode", kInstantiated, -1)
  inst->phase = kInitialization;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
  FMI_BEGIN("fmi2ExitInitializationMode", kInitialization, -1)
  Robot& r = inst->robot;
  r.apply_initial_state();
  Status st = r.check_ranges();
  if (st != Status::kError) st = r.ensure_model();
  if (st != Status::kError) st = r.check_limits();
  const fmi2Status out = flush(inst, kFn, st);
  if (out <= fmi2Warning) inst->phase = inst->type == fmi2CoSimulation ? kStepComplete : kEventMode;
  return out;
  FMI_END
}

fmi2Status fmi2Terminate(fmi2Component c) {
  FMI_BEGIN("fmi2Terminate", kStepComplete | kEventMode | kContinuousTime, -1)
  inst->phase = kTerminated;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2Reset(fmi2Component c) {
  FMI_BEGIN("fmi2Reset", kAnyAlive, -1)
  inst->robot.reset();
  inst->phase = kInstantiated;
  inst->step_failed = false;
  return fmi2OK;
  FMI_END
}

// ------------------------------------------------------------------ get / set
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
  FMI_BEGIN("fmi2GetReal", kAfterInit, -1)
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  NEED(value);
  Robot& r = inst->robot;
  for (size_t i = 0; i < nvr; ++i) {
    int g, idx;
    if (!r.decode(vr[i], g, idx)) return fail(inst, kFn, r.message);
    if (g == soafmu::kG_qdd || g == soafmu::kG_p_tip || g == soafmu::kG_quat_tip ||
        g == soafmu::kG_v_tip) {
      if (!r.s.outputs_valid && inst->phase != kError) {
        const Status st = r.update_outputs();
        if (st == Status::kError) return fail(inst, kFn, r.message);
      }
    }
    value[i] = r.get_real(g, idx);
  }
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
  FMI_BEGIN("fmi2SetReal",
            kInstantiated | kInitialization | kStepComplete | kEventMode | kContinuousTime, -1)
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  NEED(value);
  Robot& r = inst->robot;
  const bool before_sim = inst->phase & (kInstantiated | kInitialization);
  for (size_t i = 0; i < nvr; ++i) {
    int g, idx;
    if (!r.decode(vr[i], g, idx)) return fail(inst, kFn, r.message);
    const soafmu::GroupInfo& info = soafmu::kGroups[g];
    if (info.causality == soafmu::kOutput)
      return fail(inst, kFn, r.variable_name(g, idx) + " is an output and cannot be set");
    if (info.causality == soafmu::kParameter) {
      const bool ok = before_sim ||
                      (info.variability == soafmu::kTunable &&
                       (inst->phase & (kStepComplete | kEventMode)));
      if (!ok)
        return fail(inst, kFn,
                    r.variable_name(g, idx) + " is a " +
                        (info.variability == soafmu::kFixed ? "fixed" : "tunable") +
                        " parameter and cannot be set in state " + phase_name(inst->phase));
    }
    const Status st = r.set_real(g, idx, value[i]);
    if (st != Status::kOk) return flush(inst, kFn, st);
    if (before_sim && (g == soafmu::kG_q0 || g == soafmu::kG_qd0)) r.apply_initial_state();
  }
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
  FMI_BEGIN("fmi2GetInteger", kAfterInit, -1)
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  NEED(value);
  Robot& r = inst->robot;
  for (size_t i = 0; i < nvr; ++i) {
    if (vr[i] == 0) {  // dof
      value[i] = r.n();
      continue;
    }
    int g, idx;
    if (!r.decode_integer(vr[i], g, idx)) return fail(inst, kFn, r.message);
    value[i] = static_cast<fmi2Integer>(r.get_real(g, idx));
  }
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
  FMI_BEGIN("fmi2GetBoolean", kAfterInit, -1)
  (void)value;
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  return fail(inst, kFn, "unknown Boolean value reference " + std::to_string(vr[0]));
  FMI_END
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
  FMI_BEGIN("fmi2GetString", kAfterInit, -1)
  (void)value;
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  return fail(inst, kFn, "unknown String value reference " + std::to_string(vr[0]));
  FMI_END
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
  FMI_BEGIN("fmi2SetInteger", kInstantiated | kInitialization | kStepComplete | kEventMode |
                                  kContinuousTime, -1)
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  NEED(value);
  Robot& r = inst->robot;
  const bool before_sim = inst->phase & (kInstantiated | kInitialization);
  for (size_t i = 0; i < nvr; ++i) {
    if (vr[i] == 0) return fail(inst, kFn, "dof is a constant and cannot be set");
    int g, idx;
    if (!r.decode_integer(vr[i], g, idx)) return fail(inst, kFn, r.message);
    const soafmu::GroupInfo& info = soafmu::kGroups[g];
    if (!(before_sim || (info.variability == soafmu::kTunable &&
                         (inst->phase & (kStepComplete | kEventMode)))))
      return fail(inst, kFn, r.variable_name(g, idx) +
                                 " is a parameter and cannot be set in state " +
                                 phase_name(inst->phase));
    const Status st = r.set_real(g, idx, static_cast<double>(value[i]));
    if (st != Status::kOk) return flush(inst, kFn, st);
  }
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
  FMI_BEGIN("fmi2SetBoolean", kInstantiated | kInitialization | kStepComplete | kEventMode |
                                  kContinuousTime, -1)
  (void)value;
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  return fail(inst, kFn, "unknown Boolean value reference " + std::to_string(vr[0]));
  FMI_END
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
  FMI_BEGIN("fmi2SetString", kInstantiated | kInitialization | kStepComplete | kEventMode |
                                 kContinuousTime, -1)
  (void)value;
  if (nvr == 0) return fmi2OK;
  NEED(vr);
  return fail(inst, kFn, "unknown String value reference " + std::to_string(vr[0]));
  FMI_END
}

// ------------------------------------------------------------------ FMU state
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
  FMI_BEGIN("fmi2GetFMUstate", kAnyAlive, -1)
  NEED(FMUstate);
  State* s = static_cast<State*>(*FMUstate);
  if (!s) s = new State;
  *s = inst->robot.s;
  *FMUstate = s;
  return fmi2OK;
  FMI_END
}

static bool state_matches(Instance* inst, const State& s) {
  return s.magic == soafmu::kStateMagic && s.guid_hash == inst->robot.s.guid_hash &&
         s.n == inst->robot.n();
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
  FMI_BEGIN("fmi2SetFMUstate", kAnyAlive, -1)
  NEED(FMUstate);
  const State* s = static_cast<const State*>(FMUstate);
  if (!state_matches(inst, *s))
    return fail(inst, kFn, "the FMU state belongs to another FMU (GUID or dof differs)");
  std::string why;
  if (!inst->robot.check_state(*s, why))
    return fail(inst, kFn, "the FMU state is refused: its " + why);
  inst->robot.s = *s;
  inst->robot.s.params_dirty = 1;  // the models are rebuilt from the restored parameters
  inst->robot.s.outputs_valid = 0;
  if (inst->phase == kError) inst->phase = inst->last_good;
  inst->step_failed = false;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* FMUstate) {
  FMI_BEGIN("fmi2FreeFMUstate", kAnyAlive, -1)
  if (!FMUstate) return fmi2OK;  // FMI 2.0: a null pointer is ignored
  delete static_cast<State*>(*FMUstate);
  *FMUstate = nullptr;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t* size) {
  FMI_BEGIN("fmi2SerializedFMUstateSize", kAnyAlive, -1)
  NEED(FMUstate);
  NEED(size);
  *size = soafmu::kSerializedStateSize;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serialized[],
                                 size_t size) {
  FMI_BEGIN("fmi2SerializeFMUstate", kAnyAlive, -1)
  NEED(FMUstate);
  NEED(serialized);
  if (size < soafmu::kSerializedStateSize)
    return fail(inst, kFn, "buffer of " + std::to_string(size) + " bytes, need " +
                               std::to_string(soafmu::kSerializedStateSize));
  soafmu::serialize_state(*static_cast<const State*>(FMUstate),
                          reinterpret_cast<unsigned char*>(serialized));
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serialized[], size_t size,
                                   fmi2FMUstate* FMUstate) {
  FMI_BEGIN("fmi2DeSerializeFMUstate", kAnyAlive, -1)
  NEED(serialized);
  NEED(FMUstate);
  State tmp;
  std::string why;
  if (!soafmu::deserialize_state(reinterpret_cast<const unsigned char*>(serialized), size,
                                 inst->robot.s.guid_hash, inst->robot.n(), tmp, why))
    return fail(inst, kFn, why);
  if (!inst->robot.check_state(tmp, why))
    return fail(inst, kFn, "the serialized state is refused: its " + why);
  State* s = static_cast<State*>(*FMUstate);
  if (!s) s = new State;
  *s = tmp;
  *FMUstate = s;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
  FMI_BEGIN("fmi2GetDirectionalDerivative", kAfterInit & ~kError, -1)
  if (nUnknown == 0) return fmi2OK;
  NEED(vUnknown_ref);
  NEED(dvUnknown);
  if (nKnown > 0) {
    NEED(vKnown_ref);
    NEED(dvKnown);
  }
  const Status st = inst->robot.directional_derivative(
      vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown,
      inst->type == fmi2ModelExchange);
  return flush(inst, kFn, st);
  FMI_END
}

// ------------------------------------------------------------------ co-simulation
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
  FMI_BEGIN("fmi2SetRealInputDerivatives", kInitialization | kStepComplete, fmi2CoSimulation)
  (void)vr, (void)order, (void)value;
  if (nvr == 0) return fmi2OK;
  return fail(inst, kFn, "input derivatives are not supported (canInterpolateInputs=false)");
  FMI_END
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
  FMI_BEGIN("fmi2GetRealOutputDerivatives", kAfterInit, fmi2CoSimulation)
  (void)vr, (void)order, (void)value;
  if (nvr == 0) return fmi2OK;
  return fail(inst, kFn, "output derivatives are not provided (maxOutputDerivativeOrder=0)");
  FMI_END
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
  FMI_BEGIN("fmi2DoStep", kStepComplete, fmi2CoSimulation)
  (void)noSetFMUStatePriorToCurrentPoint;
  if (inst->step_failed)
    return fail(inst, kFn, "the previous step was discarded (stepFailed): restore a state "
                           "with fmi2SetFMUstate or call fmi2Reset");
  Robot& r = inst->robot;
  const double t = r.s.time;
  if (!std::isfinite(currentCommunicationPoint) ||
      std::abs(currentCommunicationPoint - t) > 1e-9 * std::max(1.0, std::abs(t)))
    return fail(inst, kFn, "currentCommunicationPoint = " + std::to_string(currentCommunicationPoint) +
                               " differs from the FMU time " + std::to_string(t));
  r.s.time = currentCommunicationPoint;
  const fmi2Status st = flush(inst, kFn, r.do_step(communicationStepSize));
  inst->step_failed = st == fmi2Discard;
  return st;
  FMI_END
}

fmi2Status fmi2CancelStep(fmi2Component c) {
  FMI_BEGIN("fmi2CancelStep", kStepComplete, fmi2CoSimulation)
  return fail(inst, kFn, "asynchronous steps are not supported");
  FMI_END
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status* value) {
  FMI_BEGIN("fmi2GetStatus", kStepComplete | kTerminated | kError, fmi2CoSimulation)
  (void)s, (void)value;
  return fmi2Discard;  // no asynchronous doStep: nothing is pending
  FMI_END
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real* value) {
  FMI_BEGIN("fmi2GetRealStatus", kStepComplete | kTerminated | kError, fmi2CoSimulation)
  NEED(value);
  if (s != fmi2LastSuccessfulTime) return fmi2Discard;
  *value = inst->robot.s.time;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer* value) {
  FMI_BEGIN("fmi2GetIntegerStatus", kStepComplete | kTerminated | kError, fmi2CoSimulation)
  (void)s, (void)value;
  return fmi2Discard;
  FMI_END
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean* value) {
  FMI_BEGIN("fmi2GetBooleanStatus", kStepComplete | kTerminated | kError, fmi2CoSimulation)
  NEED(value);
  if (s != fmi2Terminated) return fmi2Discard;
  *value = fmi2False;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String* value) {
  FMI_BEGIN("fmi2GetStringStatus", kStepComplete | kTerminated | kError, fmi2CoSimulation)
  (void)s, (void)value;
  return fmi2Discard;
  FMI_END
}

// ------------------------------------------------------------------ model exchange
fmi2Status fmi2EnterEventMode(fmi2Component c) {
  FMI_BEGIN("fmi2EnterEventMode", kEventMode | kContinuousTime, fmi2ModelExchange)
  inst->phase = kEventMode;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo* info) {
  FMI_BEGIN("fmi2NewDiscreteStates", kEventMode, fmi2ModelExchange)
  NEED(info);
  info->newDiscreteStatesNeeded = fmi2False;
  info->terminateSimulation = fmi2False;
  info->nominalsOfContinuousStatesChanged = fmi2False;
  info->valuesOfContinuousStatesChanged = fmi2False;
  info->nextEventTimeDefined = fmi2False;
  info->nextEventTime = 0.0;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
  FMI_BEGIN("fmi2EnterContinuousTimeMode", kEventMode, fmi2ModelExchange)
  inst->phase = kContinuousTime;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean* enterEventMode,
                                       fmi2Boolean* terminateSimulation) {
  FMI_BEGIN("fmi2CompletedIntegratorStep", kContinuousTime, fmi2ModelExchange)
  (void)noSetFMUStatePriorToCurrentPoint;
  NEED(enterEventMode);
  NEED(terminateSimulation);
  *enterEventMode = fmi2False;
  *terminateSimulation = fmi2False;
  return flush(inst, kFn, inst->robot.check_limits());
  FMI_END
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
  FMI_BEGIN("fmi2SetTime", kEventMode | kContinuousTime, fmi2ModelExchange)
  if (!std::isfinite(time)) return fail(inst, kFn, "time is not finite");
  inst->robot.s.time = time;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
  FMI_BEGIN("fmi2SetContinuousStates", kEventMode | kContinuousTime, fmi2ModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nx != 2 * n) return fail(inst, kFn, "nx = " + std::to_string(nx) + ", expected " + std::to_string(2 * n));
  NEED(x);
  for (size_t i = 0; i < nx; ++i)
    if (!std::isfinite(x[i]))
      return fail(inst, kFn, r.variable_name(i < n ? soafmu::kG_q : soafmu::kG_qd,
                                             static_cast<int>(i % n)) +
                                 " (continuous state " + std::to_string(i) + ") is not finite");
  std::memcpy(r.s.q, x, n * sizeof(double));
  std::memcpy(r.s.qd, x + n, n * sizeof(double));
  r.s.outputs_valid = 0;
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
  FMI_BEGIN("fmi2GetDerivatives", kAfterInit, fmi2ModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nx != 2 * n) return fail(inst, kFn, "nx = " + std::to_string(nx) + ", expected " + std::to_string(2 * n));
  NEED(derivatives);
  const Status st = r.update_outputs();
  if (st == Status::kError) return fail(inst, kFn, r.message);
  std::memcpy(derivatives, r.s.qd, n * sizeof(double));
  std::memcpy(derivatives + n, r.s.qdd, n * sizeof(double));
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
  FMI_BEGIN("fmi2GetEventIndicators", kAfterInit, fmi2ModelExchange)
  (void)eventIndicators;
  if (ni != 0) return fail(inst, kFn, "ni = " + std::to_string(ni) + ", the FMU has no event indicators");
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
  FMI_BEGIN("fmi2GetContinuousStates", kAfterInit, fmi2ModelExchange)
  Robot& r = inst->robot;
  const size_t n = static_cast<size_t>(r.n());
  if (nx != 2 * n) return fail(inst, kFn, "nx = " + std::to_string(nx) + ", expected " + std::to_string(2 * n));
  NEED(x);
  std::memcpy(x, r.s.q, n * sizeof(double));
  std::memcpy(x + n, r.s.qd, n * sizeof(double));
  return fmi2OK;
  FMI_END
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
  FMI_BEGIN("fmi2GetNominalsOfContinuousStates", kAfterInit | kInstantiated, fmi2ModelExchange)
  const size_t n = static_cast<size_t>(inst->robot.n());
  if (nx != 2 * n) return fail(inst, kFn, "nx = " + std::to_string(nx) + ", expected " + std::to_string(2 * n));
  NEED(x_nominal);
  for (size_t i = 0; i < nx; ++i) x_nominal[i] = 1.0;
  return fmi2OK;
  FMI_END
}

}  // extern "C"
