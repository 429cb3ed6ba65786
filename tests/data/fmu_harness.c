// A minimal FMI 2.0 co-simulation importer for the cross-built binaries (linux64 with
// dlopen, win64 with LoadLibrary under Wine): instantiate with each resource URI given,
// then simulate the first one with zero torque and print t and q(t), one line per step.
//   fmu_harness LIBRARY GUID STEPS URI [URI...]
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifdef _WIN32
#include <windows.h>
static void* open_library(const char* path) { return (void*)LoadLibraryA(path); }
static void* symbol(void* lib, const char* name) {
  return (void*)GetProcAddress((HMODULE)lib, name);
}
#else
#include <dlfcn.h>
static void* open_library(const char* path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void* symbol(void* lib, const char* name) { return dlsym(lib, name); }
#endif

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
  (void)env;
  (void)category;
  fprintf(stderr, "[%s] status %d: %s\n", name, (int)status, message);
}

#define LOAD(T, name) T name = (T)symbol(lib, #name); if (!name) return fail(#name)
static int fail(const char* what) { printf("missing %s\n", what); return 1; }

int main(int argc, char** argv) {
  if (argc < 5) return 2;
  void* lib = open_library(argv[1]);
  if (!lib) { printf("cannot load %s\n", argv[1]); return 1; }
  LOAD(fmi2InstantiateTYPE*, fmi2Instantiate);
  LOAD(fmi2FreeInstanceTYPE*, fmi2FreeInstance);
  LOAD(fmi2SetupExperimentTYPE*, fmi2SetupExperiment);
  LOAD(fmi2EnterInitializationModeTYPE*, fmi2EnterInitializationMode);
  LOAD(fmi2ExitInitializationModeTYPE*, fmi2ExitInitializationMode);
  LOAD(fmi2DoStepTYPE*, fmi2DoStep);
  LOAD(fmi2GetRealTYPE*, fmi2GetReal);
  fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
  const char* guid = argv[2];
  const int steps = atoi(argv[3]);
  for (int u = 4; u < argc; ++u) {  // every URI form resolves
    fmi2Component c = fmi2Instantiate("probe", fmi2CoSimulation, guid, argv[u], &cb, 0, 0);
    printf("uri %s %s\n", argv[u], c ? "ok" : "failed");
    if (c) fmi2FreeInstance(c);
  }
  fmi2Component c = fmi2Instantiate("robot", fmi2CoSimulation, guid, argv[4], &cb, 0, 0);
  if (!c) return 1;
  if (fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) > fmi2Warning) return 1;
  if (fmi2EnterInitializationMode(c) > fmi2Warning) return 1;
  if (fmi2ExitInitializationMode(c) > fmi2Warning) return 1;
  const fmi2ValueReference vr[6] = {2048, 2049, 2050, 2051, 2052, 2053};  // q[1..6]
  double q[6];
  const double h = 1e-3;
  for (int k = 0; k < steps; ++k) {
    if (fmi2DoStep(c, k * h, h, fmi2True) > fmi2Warning) return 1;
    if (fmi2GetReal(c, vr, 6, q) > fmi2Warning) return 1;
    printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", (k + 1) * h, q[0], q[1], q[2],
                q[3], q[4], q[5]);
  }
  fmi2FreeInstance(c);
  return 0;
}
