/* A small FMI 2.0 co-simulation FMU with a variable of every FMI 2.0 type, built by
   tests/test_fmu_types.py with the system C compiler against fmpy's FMI headers (nothing
   binary is checked in). Its modelDescription.xml is written by the test from the same
   value references as below.

   vr  name       type         causality  what it does
   0   real_in    Real         input
   1   real_out   Real         output     = real_in (direct feedthrough)
   2   int_in     Integer      input      a negative value is refused (fmi2Error)
   3   int_out    Integer      output     = int_in
   4   bool_in    Boolean      input
   5   bool_out   Boolean      output     = bool_in
   6   counter    Integer      output     +1 at every fmi2DoStep
   7   phase      Enumeration  output     1 + counter % 2
   8   label      String       output     "types"
*/

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
  fmi2CallbackFunctions cb;
  char name[64];  /* a copy: the importer's string need not outlive the call */
  fmi2Real real_in;
  fmi2Integer int_in;
  fmi2Boolean bool_in;
  fmi2Integer counter;
} Instance;

static void say(Instance* m, fmi2Status status, const char* msg) {
  if (m->cb.logger) m->cb.logger(m->cb.componentEnvironment, m->name, status, "error", msg);
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String location, const fmi2CallbackFunctions* cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
  (void)guid; (void)location; (void)visible; (void)logging;
  if (type != fmi2CoSimulation) return NULL;
  Instance* m = (Instance*)calloc(1, sizeof(Instance));
  if (!m) return NULL;
  m->cb = *cb;
  snprintf(m->name, sizeof m->name, "%s", name ? name : "");
  return m;
}

void fmi2FreeInstance(fmi2Component c) { free(c); }

fmi2Status fmi2Reset(fmi2Component c) {
  Instance* m = (Instance*)c;
  m->real_in = 0.0;
  m->int_in = 0;
  m->bool_in = fmi2False;
  m->counter = 0;
  return fmi2OK;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       fmi2Real v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] == 0 || vr[i] == 1) v[i] = m->real_in;
    else { say(m, fmi2Error, "fmi2GetReal: no Real variable of that value reference"); return fmi2Error; }
  }
  return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Integer v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    switch (vr[i]) {
      case 2: case 3: v[i] = m->int_in; break;
      case 6: v[i] = m->counter; break;
      case 7: v[i] = 1 + m->counter % 2; break;
      default: say(m, fmi2Error, "fmi2GetInteger: no Integer variable of that value reference");
        return fmi2Error;
    }
  }
  return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          fmi2Boolean v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] == 4 || vr[i] == 5) v[i] = m->bool_in;
    else { say(m, fmi2Error, "fmi2GetBoolean: no Boolean variable of that value reference"); return fmi2Error; }
  }
  return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String v[]) {
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] != 8) return fmi2Error;
    v[i] = "types";
  }
  (void)c;
  return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                       const fmi2Real v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] != 0) { say(m, fmi2Error, "fmi2SetReal: only real_in can be set"); return fmi2Error; }
    m->real_in = v[i];
  }
  return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Integer v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] != 2) { say(m, fmi2Error, "fmi2SetInteger: only int_in can be set"); return fmi2Error; }
    if (v[i] < 0) {
      char msg[80];
      snprintf(msg, sizeof msg, "int_in = %d is negative", (int)v[i]);
      say(m, fmi2Error, msg);
      return fmi2Error;
    }
    m->int_in = v[i];
  }
  return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                          const fmi2Boolean v[]) {
  Instance* m = (Instance*)c;
  for (size_t i = 0; i < n; ++i) {
    if (vr[i] != 4) { say(m, fmi2Error, "fmi2SetBoolean: only bool_in can be set"); return fmi2Error; }
    m->bool_in = v[i] ? fmi2True : fmi2False;
  }
  return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String v[]) {
  (void)c; (void)vr; (void)v;
  return n ? fmi2Error : fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
  (void)t; (void)h; (void)noSetPrior;
  ((Instance*)c)->counter += 1;
  return fmi2OK;
}

/* The rest of the FMI 2.0 CS API: nothing to do, or not supported. */
const char* fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char* fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String k[]) {
  (void)c; (void)on; (void)n; (void)k; return fmi2OK;
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDef, fmi2Real tol, fmi2Real t0,
                               fmi2Boolean stopDef, fmi2Real t1) {
  (void)c; (void)tolDef; (void)tol; (void)t0; (void)stopDef; (void)t1; return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate* s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate* s) { (void)c; (void)s; return fmi2Error; }
fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t* n) {
  (void)c; (void)s; (void)n; return fmi2Error;
}
fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n) {
  (void)c; (void)s; (void)b; (void)n; return fmi2Error;
}
fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate* s) {
  (void)c; (void)b; (void)n; (void)s; return fmi2Error;
}
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real dz[], fmi2Real du[]) {
  (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)dz; (void)du; return fmi2Error;
}
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer o[], const fmi2Real v[]) {
  (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer o[], fmi2Real v[]) {
  (void)c; (void)vr; (void)n; (void)o; (void)v; return fmi2Error;
}
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status* v) {
  (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real* v) {
  (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer* v) {
  (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean* v) {
  (void)c; (void)k; (void)v; return fmi2Discard;
}
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String* v) {
  (void)c; (void)k; (void)v; return fmi2Discard;
}
